"""The user cache: downloads and built assets shared by every workspace of this user.

Its root is ``$VGGTFACE_CACHE`` when set, else the platform's user cache directory
(platformdirs: ``~/.cache/vggtface`` on Linux, ``~/Library/Caches/vggtface`` on macOS).
:func:`cached_build` keeps a plugin's built :class:`~vggtface.plugin.Result` (arrays and
attrs, no files) under a key of what determines it, so that a new workspace loads it instead
of building it again. Nothing in the cache is trusted beyond what it is: an entry that cannot
be read is built again and replaced; a cache that cannot be written only costs the rebuild.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
import zipfile
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from vggtface.plugin import Result

ENV_VAR = "VGGTFACE_CACHE"


def user_cache_dir() -> Path:
    """``$VGGTFACE_CACHE``, else platformdirs' user cache directory for ``vggtface``."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(os.path.expanduser(env))
    import platformdirs

    return Path(platformdirs.user_cache_dir("vggtface", appauthor=False))


def cache_key(identity: Mapping[str, Any]) -> str:
    """24 hex digits of the sha256 of ``identity`` as canonical JSON."""
    blob = json.dumps(identity, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:24]


def _plain(value: Any) -> Any:
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _load(path: Path) -> Result:
    with np.load(path, allow_pickle=False) as data:
        attrs = json.loads(str(data["__attrs__"]))
        arrays = {k[2:]: np.array(data[k]) for k in data.files if k.startswith("a:")}
    return Result(arrays=arrays, attrs=attrs)


def cached_build(kind: str, identity: Mapping[str, Any], build: Callable[[], Result]) -> tuple[Result, bool, Path]:
    """``build()``'s Result, from ``<cache>/<kind>/<key>.npz`` when present: (result, reused, path).

    ``identity`` must hold everything the result depends on (file checksums, params, code
    version). The entry is written under a temporary name and renamed into place.
    """
    path = user_cache_dir() / kind / f"{cache_key(identity)}.npz"
    if path.is_file():
        try:
            return _load(path), True, path
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # unreadable (truncated, foreign): built again below and replaced
    result = build()
    if result.files:
        return result, False, path
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:8]}.npz")
        try:
            payload = {f"a:{k}": np.asarray(v) for k, v in result.arrays.items()}
            np.savez(tmp, __attrs__=np.array(json.dumps(result.attrs, default=_plain)), **payload)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
    except OSError:
        pass  # a read-only or full cache: the result is still returned
    return result, False, path
