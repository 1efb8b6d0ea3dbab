"""Ctrl-C and SIGTERM as one interrupt of the command line.

Both signals raise :class:`Interrupted` in the main thread, so every ``with`` block on the
way out runs: the partial store of a running stage is removed (``Workspace.begin``) and the
workspace lock released; the CLI then prints one line and exits with 128 + the signal number
(130 for Ctrl-C, 143 for SIGTERM). ``Interrupted`` is not a ``KeyboardInterrupt``, which
typer would swallow into a silent exit.

pyceres and pycolmap install glog's crash handler when imported, and it takes SIGTERM too (a
C stack dump, then death with nothing cleaned up): :class:`_KeepHandlers` puts the Python
handler back right after either extension module has initialised.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import signal
import sys
import threading
from typing import Any

GLOG_MODULES = ("pyceres", "pycolmap._core")
"""Extension modules whose initialisation replaces the process's SIGTERM handler (glog's
failure handler): pyceres is one extension module, pycolmap's is ``pycolmap._core``."""


class Interrupted(BaseException):
    """Ctrl-C or SIGTERM, raised by :func:`_on_signal`; ``signum`` says which."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def name(self) -> str:
        return "Ctrl-C" if self.signum == signal.SIGINT else signal.Signals(self.signum).name


def _on_signal(signum: int, frame: Any) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second signal must not break the clean-up
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Interrupted(signum)


class _KeepHandlers(importlib.abc.MetaPathFinder):
    """An import hook around the initialisation of :data:`GLOG_MODULES`: SIGTERM is blocked in
    the importing thread while the module initialises (a SIGTERM then waits instead of meeting
    glog's handler), the Python handlers are installed again right after, then SIGTERM is
    unblocked, so a waiting one reaches the Python handler. (A SIGTERM that the kernel hands to
    another thread during those milliseconds can still meet glog's handler.)"""

    def __init__(self) -> None:
        self._busy: set[str] = set()

    def find_spec(self, fullname: str, path: Any = None, target: Any = None):
        if fullname not in GLOG_MODULES or fullname in self._busy:
            return None
        self._busy.add(fullname)
        try:
            spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        finally:
            self._busy.discard(fullname)
        loader = getattr(spec, "loader", None)
        if spec is None or not hasattr(loader, "exec_module"):
            return None  # let the other finders answer
        run_module = loader.exec_module

        def exec_module(module: Any) -> None:
            main = threading.current_thread() is threading.main_thread()
            blocked = main and hasattr(signal, "pthread_sigmask")
            if blocked:
                signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
            try:
                run_module(module)
            finally:
                reinstall()
                if blocked:
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})

        loader.exec_module = exec_module
        return spec


_HOOK = _KeepHandlers()
_INSTALLED: dict[int, Any] = {}


def reinstall() -> None:
    """Put the handlers of :func:`install` back (after a C library replaced them)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum, handler in _INSTALLED.items():
        signal.signal(signum, handler)


def install() -> dict[int, Any]:
    """Make SIGINT and SIGTERM raise :class:`Interrupted` (main thread only; a handler that
    is neither Python's default nor the system's is left alone). Returns the previous
    handlers for :func:`restore`."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is not threading.main_thread():
        return previous
    defaults = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
    for signum, default in defaults.items():
        if signal.getsignal(signum) is default:
            previous[signum] = signal.signal(signum, _on_signal)
            _INSTALLED[signum] = _on_signal
    if previous and _HOOK not in sys.meta_path:  # (a module imported before this was replaced above)
        sys.meta_path.insert(0, _HOOK)
    return previous


def restore(previous: dict[int, Any]) -> None:
    """Undo :func:`install` (tests call ``main`` many times in one process)."""
    for signum, handler in previous.items():
        signal.signal(signum, handler)
        _INSTALLED.pop(signum, None)
    if not _INSTALLED and _HOOK in sys.meta_path:
        sys.meta_path.remove(_HOOK)
