"""The local executor: long-lived worker processes on this machine (no Ray needed).

Each worker is a fresh interpreter (``python -m vggtface.batch.worker_main``, so the caller's
``__main__`` is never re-imported) running :func:`vggtface.batch.worker.serve` on two pipes of
its own; the scheduler gives it one task at a time, so when a process dies (killed,
out of memory) the task it was running is known and retried on a fresh process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.connection import wait as mp_wait
from typing import Any

from vggtface.batch.plan import CPU_POOL

LOST = "lost"


@dataclass
class LocalWorker:
    """One worker process of a pool."""

    id: str
    pool: str
    process: Any
    conn: Any
    started: float
    pid: int
    started_wall: float = 0.0
    ready_seconds: float | None = None
    busy: bool = False
    pids: list[int] = field(default_factory=list)


THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def worker_env() -> dict[str, str]:
    """The environment of a worker: this one, with one compute thread per worker (torch, BLAS)
    unless the caller set OMP_NUM_THREADS & co. The workers already fill the cores; more threads
    each would only make them compete (Ray does the same for its actors)."""
    env = dict(os.environ)
    for var in THREAD_VARS:
        env.setdefault(var, "1")
    env.setdefault("VGGTFACE_QUIET", "1")
    return env


class LocalBackend:
    """Worker processes on this machine, one pipe each."""

    name = "local"

    def __init__(self) -> None:
        self.workers: list[LocalWorker] = []

    def default_workers(self, pools: list[str]) -> dict[str, int]:
        """One worker per model pool; the other cores (at least one) for the CPU stages."""
        cores = os.cpu_count() or 2
        return {p: (max(1, cores - 1) if p == CPU_POOL else 1) for p in pools}

    def describe(self) -> str:
        return f"local processes on {os.cpu_count() or '?'} cores"

    def start(self, wid: str, pool: str) -> LocalWorker:
        to_worker_r, to_worker_w = os.pipe()
        from_worker_r, from_worker_w = os.pipe()
        t0, wall = time.perf_counter(), time.time()
        proc = subprocess.Popen(
            [sys.executable, "-m", "vggtface.batch.worker_main", str(to_worker_r), str(from_worker_w)],
            pass_fds=(to_worker_r, from_worker_w), stdin=subprocess.DEVNULL, close_fds=True, env=worker_env(),
        )
        os.close(to_worker_r)
        os.close(from_worker_w)
        conn = _Duplex(Connection(from_worker_r, writable=False), Connection(to_worker_w, readable=False))
        worker = LocalWorker(wid, pool, proc, conn, t0, proc.pid, started_wall=wall, pids=[proc.pid])
        self.workers.append(worker)
        return worker

    def submit(self, worker: LocalWorker, task: dict[str, Any]) -> None:
        worker.busy = True
        try:
            worker.conn.writer.send(task)
        except OSError:  # the process is gone: wait() reads its pipe's end and reports it lost
            pass

    def wait(self, timeout: float) -> list[tuple[LocalWorker, Any]]:
        """Answers (or :data:`LOST`) of the busy workers that finished within ``timeout`` seconds."""
        busy = [w for w in self.workers if w.busy]
        if not busy:
            time.sleep(min(timeout, 0.05))
            return []
        handles = {w.conn.reader: w for w in busy}  # a dead worker's pipe reads as end-of-file
        out: list[tuple[LocalWorker, Any]] = []
        done: set[str] = set()
        for h in mp_wait(list(handles), timeout=timeout):
            w = handles[h]
            if w.id in done:
                continue
            answer = self._read(w)
            if answer is None:
                continue
            done.add(w.id)
            w.busy = False
            out.append((w, answer))
        return out

    def _read(self, w: LocalWorker) -> Any:
        while True:
            try:
                if not w.conn.reader.poll():
                    return LOST if w.process.poll() is not None else None
                msg = w.conn.reader.recv()
            except (EOFError, OSError):
                return LOST
            if isinstance(msg, dict) and msg.get("ready"):  # its start-up: interpreter + imports, by the wall clock
                w.ready_seconds = float(msg.get("time", time.time())) - w.started_wall
                continue
            return msg

    def restart(self, worker: LocalWorker) -> LocalWorker:
        """A fresh process in place of a lost one (same id and pool)."""
        try:
            worker.conn.close()
        except OSError:
            pass
        if worker.process.poll() is None:
            worker.process.kill()
        worker.process.wait(timeout=10)
        self.workers.remove(worker)
        fresh = self.start(worker.id, worker.pool)
        fresh.pids = worker.pids + [fresh.pid]
        return fresh

    def stop(self) -> None:
        for w in self.workers:
            try:
                w.conn.writer.send(None)
            except (OSError, BrokenPipeError):
                pass
        deadline = time.perf_counter() + 10
        for w in self.workers:
            try:
                w.process.wait(timeout=max(0.1, deadline - time.perf_counter()))
            except subprocess.TimeoutExpired:
                w.process.kill()
                w.process.wait(timeout=10)
            try:
                w.conn.close()
            except OSError:
                pass


class _Duplex:
    """The two one-way pipes of a worker."""

    def __init__(self, reader: Connection, writer: Connection):
        self.reader, self.writer = reader, writer

    def close(self) -> None:
        for c in (self.reader, self.writer):
            try:
                c.close()
            except OSError:
                pass
