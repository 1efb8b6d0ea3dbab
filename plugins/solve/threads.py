"""Limit OpenBLAS threads while a solver runs.

On a small shared CPU, OpenBLAS' threads on the many small matrix-vector products of a solve
make it several times slower; ``blas_threads(1)`` pins them to one (found through the loaded
library's ``*openblas*_set_num_threads*`` symbol; a no-op where it cannot be found).
"""

from __future__ import annotations

import ctypes
import re
from contextlib import contextmanager
from typing import Iterator


def _openblas() -> list:
    """(setter, getter) pairs of every OpenBLAS loaded in this process (numpy's, scipy's)."""
    try:
        maps = open("/proc/self/maps").read()
    except OSError:
        return []
    found = []
    for path in sorted(set(re.findall(r"\S*openblas\S*\.so\S*", maps))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in (
            "scipy_openblas_set_num_threads64_",
            "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_",
            "openblas_set_num_threads",
        ):
            setter = getattr(lib, name, None)
            getter = getattr(lib, name.replace("set_", "get_"), None)
            if setter is not None and getter is not None:
                found.append((setter, getter))
                break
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
