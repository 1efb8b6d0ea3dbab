"""Threads around a solve: OpenBLAS' limited while a solver runs, and work done beside it.

On a small shared CPU, OpenBLAS' threads on the many small matrix-vector products of a solve
make it several times slower; ``blas_threads(1)`` pins them to one (found through the loaded
library's ``*openblas*_set_num_threads*`` symbol; a no-op where it cannot be found).

The Ceres solve runs on one core with the GIL released; :class:`Meanwhile` work registered with
:func:`meanwhile` (what depends on the inputs alone, such as the face masks' outline distance)
starts on a worker thread when it begins (:func:`start_meanwhile`, called by the solver).
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any, Iterator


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


_WORKER = threading.local()
"""``on`` is set on the threads :class:`Meanwhile` starts."""


def beside_solver() -> bool:
    """Whether this code runs on a :class:`Meanwhile` worker, beside the solver (not in line)."""
    return getattr(_WORKER, "on", False)


class Meanwhile:
    """A computation on the solve's inputs alone, run on a worker thread while the Ceres solver runs
    (``pyceres.solve`` releases the GIL; started earlier, the worker and the solve's own Python would
    only take turns at it), or in line when its result is asked for before any solver started it."""

    def __init__(self, fn: Callable[..., Any], *args: Any):
        self._fn, self._args = fn, args
        self._thread: threading.Thread | None = None
        self._done = False
        self._out: Any = None
        self._error: BaseException | None = None

    def _run(self) -> None:
        try:
            self._out = self._fn(*self._args)
        except BaseException as error:  # raised again by result(), on the caller's thread
            self._error = error
        self._done = True

    def _run_beside(self) -> None:
        _WORKER.on = True
        self._run()

    def start(self) -> None:
        """Start it on a worker thread, unless it was started or done already."""
        if self._thread is None and not self._done:
            self._thread = threading.Thread(target=self._run_beside, name="vggtface-meanwhile", daemon=True)
            self._thread.start()

    def result(self) -> Any:
        """Its result: waited for when it runs on the worker, computed here when it never started."""
        if self._thread is not None:
            self._thread.join()
        elif not self._done:
            self._run()
        if self._error is not None:
            raise self._error
        return self._out


_WAITING: ContextVar[tuple[Meanwhile, ...]] = ContextVar("vggtface_solve_meanwhile", default=())


@contextmanager
def meanwhile(*work: Meanwhile | None) -> Iterator[None]:
    """Within the block, the next solver run (:func:`start_meanwhile`) starts ``work`` beside it."""
    token = _WAITING.set(_WAITING.get() + tuple(w for w in work if w is not None))
    try:
        yield
    finally:
        _WAITING.reset(token)


def start_meanwhile() -> None:
    """Start the work waiting for a solver (:func:`meanwhile`): called just before the GIL is released."""
    for work in _WAITING.get():
        work.start()
