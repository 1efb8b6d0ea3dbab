"""Content identities of external files (inputs, weights, templates) for fingerprints.

One sha256 of a file's bytes, memoised per (path, size, mtime) so that a cached re-run does
not hash gigabytes of weights or a video again; :func:`quick_identity` hashes only the size and
the first and last 8 MiB of a checkpoint.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Sequence

_SHA_CACHE: dict[tuple[str, int, int], str] = {}


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (memoised while its size and mtime stay the same)."""
    p = Path(path)
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _SHA_CACHE:
        digest = hashlib.sha256()
        with open(p, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 22), b""):
                digest.update(chunk)
        _SHA_CACHE[key] = digest.hexdigest()
    return _SHA_CACHE[key]


def files_identity(paths: Sequence[Path], names: Sequence[str] | None = None) -> str:
    """``sha256:`` of the (name, content sha256) pairs of ``paths``: changes when any file changes."""
    h = hashlib.sha256()
    for i, p in enumerate(paths):
        name = names[i] if names is not None else p.name
        h.update(name.encode("utf-8") + b"\0" + file_sha256(p).encode("ascii") + b"\n")
    return "sha256:" + h.hexdigest()


def folder_identity(folder: Path) -> str:
    """Identity of every regular file directly in ``folder`` (photos and sidecar files alike)."""
    files = sorted((p for p in Path(folder).iterdir() if p.is_file()), key=lambda p: p.name)
    return files_identity(files)


QUICK_CHUNK = 8 << 20


def quick_identity(path: Path) -> str:
    """``size:<bytes>:sha256:<hex>`` of the file's size and its first and last 8 MiB.

    Hashing a multi-GB checkpoint on every run would be slow; re-saved or replaced weights change
    these bytes. ``missing`` when the file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        return "missing"
    size = path.stat().st_size
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read(QUICK_CHUNK))
        if size > 2 * QUICK_CHUNK:
            f.seek(size - QUICK_CHUNK)
            h.update(f.read(QUICK_CHUNK))
        elif size > QUICK_CHUNK:
            h.update(f.read())
    return f"size:{size}:sha256:{h.hexdigest()}"
