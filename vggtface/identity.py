"""Content identities of external files (inputs, weights, templates) for fingerprints.

One sha256 of a file's bytes, memoised per (path, size, mtime) so that a cached re-run does
not hash gigabytes of weights or a video again: in the process, and across processes in
``file-sha256.json`` of the user cache (as git's index and DVC do; a file modified less than
:data:`SETTLE_SECONDS` before it was hashed is not remembered there, since a coarse clock
could give its next version the same mtime). :func:`quick_identity` hashes only the size and
the first and last 8 MiB of a checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import uuid
from pathlib import Path
from typing import Sequence

from vggtface.user_cache import user_cache_dir

_SHA_CACHE: dict[str, str] = {}
_PERSISTED: dict[str, str] | None = None  # the user cache's memo, read once
_UNSAVED: dict[str, str] = {}
SETTLE_SECONDS = 2.0
MEMO_ENTRIES = 20000  # the memo keeps the newest entries
MEMO_FILE = "file-sha256.json"


def _memo() -> dict[str, str]:
    global _PERSISTED
    if _PERSISTED is None:
        try:
            value = json.loads((user_cache_dir() / MEMO_FILE).read_text())
            _PERSISTED = {str(k): str(v) for k, v in value.items()} if isinstance(value, dict) else {}
        except (OSError, ValueError):  # absent or unreadable: an empty memo (only costs hashing)
            _PERSISTED = {}
    return _PERSISTED


def _save_memo() -> None:
    """Merge this process's new entries into the user cache's memo (atomic replace; best effort)."""
    if not _UNSAVED:
        return
    memo = _memo()
    memo.update(_UNSAVED)
    _UNSAVED.clear()
    while len(memo) > MEMO_ENTRIES:
        memo.pop(next(iter(memo)))
    path = user_cache_dir() / MEMO_FILE
    tmp = path.with_name(f".{MEMO_FILE}.{uuid.uuid4().hex}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(memo))
        os.replace(tmp, path)
    except OSError:  # a read-only cache only costs hashing again
        tmp.unlink(missing_ok=True)


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (memoised while its path, size and mtime stay the same)."""
    p = Path(path)
    st = p.stat()
    key = f"{p.resolve()}\0{st.st_size}\0{st.st_mtime_ns}"
    found = _SHA_CACHE.get(key) or _memo().get(key)
    if found is None:
        digest = hashlib.sha256()
        with open(p, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 22), b""):
                digest.update(chunk)
        found = digest.hexdigest()
        if time.time() - st.st_mtime_ns / 1e9 > SETTLE_SECONDS:
            _UNSAVED[key] = found
    _SHA_CACHE[key] = found
    return found


def files_identity(paths: Sequence[Path], names: Sequence[str] | None = None) -> str:
    """``sha256:`` of the (name, content sha256) pairs of ``paths``: changes when any file changes."""
    h = hashlib.sha256()
    for i, p in enumerate(paths):
        name = names[i] if names is not None else p.name
        h.update(name.encode("utf-8") + b"\0" + file_sha256(p).encode("ascii") + b"\n")
    _save_memo()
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
