"""Errors the user can fix, and faults of the environment told as one sentence.

The CLI prints a :class:`UserError`'s one sentence and exits with status 2; an ``OSError``
that the machine causes (disk full, permission denied, read-only file system, a name too
long) is told the same way by :func:`environment_fault`.
"""

from __future__ import annotations

import errno


class UserError(Exception):
    """A mistake the user can fix (bad file, bad parameter, missing weights).

    The message must be one sentence naming the file or parameter at fault and what to do;
    the CLI prints it without a traceback and exits with status 2, and nothing already
    computed is lost.
    """


ENVIRONMENT_ERRNOS = frozenset(
    getattr(errno, name) for name in
    ("ENOSPC", "EDQUOT", "EROFS", "EACCES", "EPERM", "ENAMETOOLONG", "EMFILE", "ENFILE", "EIO", "EFBIG")
    if hasattr(errno, name)
)
"""The errno values that mean the machine, not vggtface, is at fault."""


def _os_errors(exc: BaseException):
    """``exc`` and the exceptions it was raised from or during, outermost first."""
    seen: set[int] = set()
    todo = [exc]
    while todo:
        cur = todo.pop(0)
        if cur is None or id(cur) in seen:
            continue
        seen.add(id(cur))
        yield cur
        todo += [cur.__cause__, cur.__context__, *getattr(cur, "exceptions", ())]


def environment_fault(exc: BaseException, where: str | None = None) -> str | None:
    """One sentence for an exception the environment caused, or None.

    ``exc`` (or one it was raised from) is an ``OSError`` whose errno is in
    :data:`ENVIRONMENT_ERRNOS`, or a ``MemoryError``; ``where`` names the workspace when the
    error does not carry a file name (a write of a data chunk)."""
    for cur in _os_errors(exc):
        if isinstance(cur, MemoryError):
            return ("Out of memory; close other programs, or run with fewer or smaller views, then re-run "
                    "(completed stages are kept).")
        if isinstance(cur, OSError) and cur.errno in ENVIRONMENT_ERRNOS:
            return os_error_sentence(cur, where)
    return None


def os_error_sentence(exc: OSError, where: str | None = None) -> str:
    """One sentence for an ``OSError`` of the environment: what happened to which file, and what to do."""
    path = exc.filename if exc.filename is not None else where
    name = f" {path}" if path else ""
    code = exc.errno
    if code in (errno.ENOSPC, getattr(errno, "EDQUOT", -1), getattr(errno, "EFBIG", -1)):
        return (f"No space left to write{name} ({exc.strerror}); free some space or give -w a folder on another disk, "
                f"then re-run: the completed stages are kept.")
    if code == errno.EROFS:
        return f"Cannot write{name}: it is on a read-only file system; give -w a folder on a writable disk."
    if code in (errno.EACCES, errno.EPERM):
        return (f"Permission denied for{name or ' a file'}; make it readable and writable for this user, "
                f"or give another path.")
    if code == errno.ENAMETOOLONG:
        return (f"The path{name} is too long for its file system (a name holds at most 255 bytes); "
                f"give a shorter path.")
    if code in (errno.EMFILE, errno.ENFILE):
        return f"Too many open files (at{name}); raise the limit (`ulimit -n 4096`) and re-run."
    return f"The disk failed to read or write{name} ({exc.strerror}); check the disk, then re-run."
