"""``python -m vggtface.batch.worker_main READ_FD WRITE_FD``: a local executor's worker process.

A module of its own, which nothing imports: run with ``-m``, the module that ``vggtface.batch``
imports (:mod:`vggtface.batch.worker`) would be executed a second time as ``__main__`` (and
Python warns about it on every start).
"""

from __future__ import annotations

import sys
from multiprocessing.connection import Connection

from vggtface.batch.worker import serve


class _Pipes:
    """The worker's end of its two pipes, as the one duplex connection ``serve`` expects."""

    def __init__(self, reader: Connection, writer: Connection):
        self.reader, self.writer = reader, writer

    def send(self, obj) -> None:
        self.writer.send(obj)

    def recv(self):
        return self.reader.recv()


def main(argv: list[str] | None = None) -> int:
    """Serve tasks on the pipes whose file descriptors are READ_FD and WRITE_FD."""
    args = sys.argv[1:] if argv is None else argv
    serve(_Pipes(Connection(int(args[0]), writable=False), Connection(int(args[1]), readable=False)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
