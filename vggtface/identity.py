"""Content identities of external files (inputs, weights, templates) for fingerprints.

One sha256 of a file's bytes, memoised per (path, size, mtime_ns, inode, ctime_ns) so that a
cached re-run does not hash gigabytes of weights or a video again: in the process, and across
processes in ``file-sha256.json`` of the user cache (as git's index does; a file modified less
than :data:`SETTLE_SECONDS` before it was hashed is not remembered there, since a coarse clock
could give its next version the same times). The status-change time is part of the key because
no user tool can set it: a file rewritten in place with its size and mtime restored (``touch
-r``, ``cp -p``, an editor that keeps times) has a new ctime and is hashed again; a chmod or a
rename only costs a re-hash, never a different identity. :func:`quick_identity` hashes only the
size and the first and last 8 MiB of a checkpoint.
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


def memo_key(path: Path, st: os.stat_result) -> str:
    """The memo's key of a file: its resolved path, size, mtime, inode and status-change time (ns)."""
    return f"{path.resolve()}\0{st.st_size}\0{st.st_mtime_ns}\0{st.st_ino}\0{st.st_ctime_ns}"


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (memoised while its :func:`memo_key` stays the same)."""
    p = Path(path)
    st = p.stat()
    key = memo_key(p, st)
    found = _SHA_CACHE.get(key) or _memo().get(key)
    if found is None:
        digest = hashlib.sha256()
        with open(p, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 22), b""):
                digest.update(chunk)
        found = digest.hexdigest()
        if time.time() - max(st.st_mtime_ns, st.st_ctime_ns) / 1e9 > SETTLE_SECONDS:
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


OS_METADATA = frozenset({"thumbs.db", "ehthumbs.db", "desktop.ini", "icon\r"})
"""File names (lower case) that file managers write into folders: never a user's data."""


def is_user_file(path: Path) -> bool:
    """A regular file that is not hidden (``.DS_Store``, ``._IMG_1.jpg``, ``.nfs...``) nor an OS
    metadata file (:data:`OS_METADATA`)."""
    name = path.name
    return not name.startswith(".") and name.lower() not in OS_METADATA and path.is_file()


def folder_identity(folder: Path) -> str:
    """Identity of the user files directly in ``folder`` (:func:`is_user_file`; hidden files and
    OS metadata left out)."""
    files = sorted((p for p in Path(folder).iterdir() if is_user_file(p)), key=lambda p: p.name)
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
