"""Checksum-verified download of the official VGGTFace template assets into a local cache.

The files come from the reference repository at a pinned commit; each is written to a
temporary name, its sha256 is checked, and only then is it renamed into the cache, so a
wrong or truncated download never lands there. ``http(s)://`` and ``file://`` URLs work
(``urllib``); tests use a local server.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path

from vggtface.identity import file_sha256
from vggtface.errors import UserError
from vggtface.user_cache import user_cache_dir

REFERENCE_REPO = "grignarder/vggtface"
REFERENCE_COMMIT = "ef3c7119bbf22acfed7ea9407107d09ea94668fa"
BASE_URL = f"https://raw.githubusercontent.com/{REFERENCE_REPO}/{REFERENCE_COMMIT}/assets"
ASSETS: dict[str, str] = {
    "flame_template.ply": "266aa6c8be97c0d7f7dcc54812fbf60883d0f38fccb71d210baf6b9480ab110d",
    "flame_template_uvs.npy": "96bc516d91448e727e26df0e388f5dbd425a3094d27757bdaf054b65f5d2e403",
}


def default_cache_dir() -> Path:
    """The user cache (``$VGGTFACE_CACHE``, else the platform's: ``~/.cache/vggtface`` on
    Linux), then ``assets/<commit>``."""
    return user_cache_dir() / "assets" / REFERENCE_COMMIT[:12]


def fetch_file(url: str, sha256: str, dest: str | Path, timeout: float = 60.0) -> Path:
    """Return ``dest`` holding the bytes at ``url`` with the given sha256.

    A cached file with the right checksum is reused without any network access. Raises
    :class:`UserError` when the download fails or its checksum differs (nothing is cached then).
    """
    import urllib.error
    import urllib.request

    dest = Path(dest)
    if dest.is_file() and file_sha256(dest) == sha256:
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.{uuid.uuid4().hex}.part")
    h = hashlib.sha256()
    try:
        try:
            with urllib.request.urlopen(url, timeout=timeout) as resp, open(tmp, "wb") as out:
                for block in iter(lambda: resp.read(1 << 20), b""):
                    h.update(block)
                    out.write(block)
        except (urllib.error.URLError, OSError, ValueError) as exc:
            reason = getattr(exc, "reason", exc)
            raise UserError(
                f"Could not download the template file {url} ({reason}); check the network or set VGGTFACE_TEMPLATE to "
                "a local copy."
            ) from None
        got = h.hexdigest()
        if got != sha256:
            raise UserError(
                f"The downloaded template file {url} has sha256 {got}, expected {sha256}; nothing was cached, set "
                "VGGTFACE_TEMPLATE to a verified local copy."
            )
        os.replace(tmp, dest)
    finally:
        if tmp.exists():
            tmp.unlink()
    return dest


def fetch_assets(cache_dir: str | Path | None = None, base_url: str = BASE_URL) -> dict[str, Path]:
    """Download (or reuse) every file of :data:`ASSETS` into ``cache_dir``: name -> path."""
    root = Path(cache_dir) if cache_dir else default_cache_dir()
    return {name: fetch_file(f"{base_url.rstrip('/')}/{name}", sha, root / name) for name, sha in ASSETS.items()}
