"""The local executor: long-lived worker processes on this machine (no Ray needed).

Each worker is a ``spawn``-started process running :func:`vggtface.batch.worker.serve` with a
pipe of its own; the scheduler gives it one task at a time, so when a process dies (killed,
out of memory) the task it was running is known and retried on a fresh process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from multiprocessing.connection import wait as mp_wait
from typing import Any

from vggtface.batch.plan import CPU_POOL
from vggtface.batch.worker import serve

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
    ready_seconds: float | None = None
    busy: bool = False
    pids: list[int] = field(default_factory=list)


class LocalBackend:
    """Worker processes on this machine, one pipe each."""

    name = "local"

    def __init__(self) -> None:
        self._ctx = mp.get_context("spawn")
        self.workers: list[LocalWorker] = []

    def default_workers(self, pools: list[str]) -> dict[str, int]:
        """One worker per model pool; the other cores (at least one) for the CPU stages."""
        cores = os.cpu_count() or 2
        return {p: (max(1, cores - 1) if p == CPU_POOL else 1) for p in pools}

    def describe(self) -> str:
        return f"local processes on {os.cpu_count() or '?'} cores"

    def start(self, wid: str, pool: str) -> LocalWorker:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=serve, args=(child,), name=f"vggtface-batch-{wid}", daemon=True)
        t0 = time.perf_counter()
        proc.start()
        child.close()
        worker = LocalWorker(wid, pool, proc, parent, t0, proc.pid, pids=[proc.pid])
        self.workers.append(worker)
        return worker

    def submit(self, worker: LocalWorker, task: dict[str, Any]) -> None:
        worker.busy = True
        worker.conn.send(task)

    def wait(self, timeout: float) -> list[tuple[LocalWorker, Any]]:
        """Answers (or :data:`LOST`) of the busy workers that finished within ``timeout`` seconds."""
        busy = [w for w in self.workers if w.busy]
        if not busy:
            time.sleep(min(timeout, 0.05))
            return []
        handles = {}
        for w in busy:
            handles[w.conn] = w
            handles[w.process.sentinel] = w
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
                if not w.conn.poll():
                    return LOST if not w.process.is_alive() else None
                msg = w.conn.recv()
            except (EOFError, OSError):
                return LOST
            if isinstance(msg, dict) and msg.get("ready"):
                w.ready_seconds = time.perf_counter() - w.started
                continue
            return msg

    def restart(self, worker: LocalWorker) -> LocalWorker:
        """A fresh process in place of a lost one (same id and pool)."""
        try:
            worker.conn.close()
        except OSError:
            pass
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join(timeout=5)
        self.workers.remove(worker)
        fresh = self.start(worker.id, worker.pool)
        fresh.pids = worker.pids + [fresh.pid]
        return fresh

    def stop(self) -> None:
        for w in self.workers:
            try:
                w.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        deadline = time.perf_counter() + 10
        for w in self.workers:
            w.process.join(timeout=max(0.1, deadline - time.perf_counter()))
            if w.process.is_alive():
                w.process.kill()
                w.process.join(timeout=5)
            try:
                w.conn.close()
            except OSError:
                pass
