"""The solve on one core: OpenBLAS' and OpenCV's thread pools limited while it runs.

On a small shared CPU, OpenBLAS' threads on the many small matrix-vector products of a solve
make it several times slower; ``blas_threads(1)`` pins them to one (found through the loaded
library's ``*openblas*_set_num_threads*`` symbol; a no-op where it cannot be found).
``opencv_threads(1)`` does the same for OpenCV's (the face masks' distance transforms), so
that a solve's CPU time is its wall time.
"""

from __future__ import annotations

import ctypes
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


_FOUND: dict[str, tuple | None] = {}
"""(setter, getter) of each OpenBLAS library path seen in this process (None: no such symbols)."""


def _openblas_paths(maps: str) -> list[str]:
    """The OpenBLAS shared libraries among the mapped files of ``/proc/self/maps``' text."""
    paths = set()
    for line in maps.splitlines():
        if "openblas" in line:
            fields = line.split(maxsplit=5)
            if len(fields) == 6 and "openblas" in Path(fields[5]).name and ".so" in fields[5]:
                paths.add(fields[5])
    return sorted(paths)


def _symbols(path: str) -> tuple | None:
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    for name in (
        "scipy_openblas_set_num_threads64_",
        "scipy_openblas_set_num_threads",
        "openblas_set_num_threads64_",
        "openblas_set_num_threads",
    ):
        setter = getattr(lib, name, None)
        getter = getattr(lib, name.replace("set_", "get_"), None)
        if setter is not None and getter is not None:
            return setter, getter
    return None


def _openblas() -> list:
    """(setter, getter) pairs of every OpenBLAS loaded in this process (numpy's, scipy's)."""
    try:
        maps = open("/proc/self/maps").read()
    except OSError:
        return []
    found = []
    for path in _openblas_paths(maps):
        if path not in _FOUND:
            _FOUND[path] = _symbols(path)
        if _FOUND[path] is not None:
            found.append(_FOUND[path])
    return found


@contextmanager
def blas_threads(n: int) -> Iterator[None]:
    """Run the block with at most ``n`` OpenBLAS threads (restored afterwards)."""
    import scipy.linalg  # noqa: F401  (load scipy's BLAS too, so it is found)

    libs = _openblas()
    old = [int(g()) for _, g in libs]
    for s, _ in libs:
        s(int(n))
    try:
        yield
    finally:
        for (s, _), o in zip(libs, old):
            s(o)


@contextmanager
def opencv_threads(n: int) -> Iterator[None]:
    """Run the block with OpenCV's thread pool at ``n`` threads (restored afterwards)."""
    import cv2

    old = cv2.getNumThreads()
    cv2.setNumThreads(int(n))
    try:
        yield
    finally:
        cv2.setNumThreads(old)
