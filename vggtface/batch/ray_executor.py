"""The Ray executor: one Ray actor per worker, with its resources declared.

Model workers (``geometry``, ``uv``) are actors with ``num_gpus`` (a share of a GPU each: with
one GPU and two model pools, 0.5 each; 0 on a cluster without GPUs) and half a CPU; CPU
workers are actors with one CPU each, as many as the cluster's CPUs left over. ``address``
joins a running cluster (``ray start --head`` ...); without it the executor uses the Ray
instance this process already initialised, or starts a local one. Ray is the optional extra
``pip install vggtface[ray]``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from vggtface.batch.plan import CPU_POOL
from vggtface.batch.worker import run_phase
from vggtface.errors import UserError

LOST = "lost"
MODEL_CPUS = 0.5
"""CPUs declared by a model worker (it mostly waits on its GPU)."""


def _import_ray():
    try:
        import ray
    except ImportError:
        raise UserError(
            "--executor ray needs Ray: run `pip install 'vggtface[ray]'` (or use --executor local)."
        ) from None
    return ray


@dataclass
class RayWorker:
    id: str
    pool: str
    actor: Any
    pid: int
    started: float
    ready_seconds: float | None = None
    busy: bool = False
    ref: Any = None
    pids: list[int] = field(default_factory=list)


class RayBackend:
    """Ray actors as batch workers (see the module docstring)."""

    name = "ray"

    def __init__(self, address: str | None = None, model_gpus: float | None = None):
        ray = _import_ray()
        self._ray = ray
        self._owns = False
        if not ray.is_initialized():
            try:
                ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
            except ConnectionError as exc:
                raise UserError(
                    f"Cannot connect to the Ray cluster at {address} ({exc}); start it with `ray start --head` or fix "
                    "--address."
                ) from None
            self._owns = True
        res = ray.cluster_resources()
        self.cpus = float(res.get("CPU", 0.0))
        self.gpus = float(res.get("GPU", 0.0))
        self.model_gpus = model_gpus
        self.workers: list[RayWorker] = []
        self._actor_cls = None

    def describe(self) -> str:
        return f"Ray cluster with {self.cpus:g} CPUs and {self.gpus:g} GPUs"

    def _gpu_share(self, model_pools: int) -> float:
        if self.model_gpus is not None:
            return float(self.model_gpus)
        if self.gpus <= 0 or model_pools == 0:
            return 0.0
        return (1.0 if self.gpus >= 1 else self.gpus) / model_pools

    def default_workers(self, pools: list[str]) -> dict[str, int]:
        """Model workers: one per GPU (at least one); CPU workers: the CPUs the model workers leave."""
        model = [p for p in pools if p != CPU_POOL]
        per_model = max(1, int(self.gpus)) if self.gpus >= 1 else 1
        out = {p: per_model for p in model}
        if CPU_POOL in pools:
            left = self.cpus - MODEL_CPUS * per_model * len(model)
            out[CPU_POOL] = max(1, int(math.floor(left + 1e-9)))
        return out

    def check(self, counts: dict[str, int]) -> None:
        """Refuse worker counts the cluster cannot place (they would wait forever)."""
        model = [p for p in counts if p != CPU_POOL]
        share = self._gpu_share(len(model))
        need_cpu = sum(counts[p] * (MODEL_CPUS if p != CPU_POOL else 1.0) for p in counts)
        need_gpu = sum(counts[p] * share for p in model)
        if need_cpu > self.cpus + 1e-9 or need_gpu > self.gpus + 1e-9:
            raise UserError(
                f"The workers asked for need {need_cpu:g} CPUs and {need_gpu:g} GPUs but the Ray cluster has "
                f"{self.cpus:g} CPUs and {self.gpus:g} GPUs; lower --workers (or --model-gpus) or add nodes."
            )

    def _cls(self):
        if self._actor_cls is None:
            import os

            ray = self._ray
            # --offline (and HF_HUB_OFFLINE) on every node, not only where the driver runs
            offline = {k: os.environ[k] for k in ("VGGTFACE_OFFLINE", "HF_HUB_OFFLINE") if k in os.environ}

            @ray.remote(max_restarts=0, max_task_retries=0)
            class BatchWorker:
                def __init__(self) -> None:
                    import os

                    os.environ.setdefault("VGGTFACE_QUIET", "1")
                    os.environ.update(offline)

                def pid(self) -> int:
                    import os

                    return os.getpid()

                def run(self, task: dict) -> dict:
                    return run_phase(task)

            self._actor_cls = BatchWorker
        return self._actor_cls

    def start_many(self, specs: list[tuple[str, str]]) -> list[RayWorker]:
        """Start actors for (id, pool) pairs together and wait until each answers its pid."""
        model = len({p for _, p in specs if p != CPU_POOL}) or 1
        cls = self._cls()
        t0 = time.perf_counter()
        actors = []
        for wid, pool in specs:
            opts = (
                {"num_cpus": 1.0, "num_gpus": 0}
                if pool == CPU_POOL
                else {"num_cpus": MODEL_CPUS, "num_gpus": self._gpu_share(model)}
            )
            actors.append((wid, pool, cls.options(**opts).remote()))
        pids = self._ray.get([a.pid.remote() for _, _, a in actors])
        out = []
        for (wid, pool, actor), pid in zip(actors, pids):
            w = RayWorker(wid, pool, actor, int(pid), t0, time.perf_counter() - t0, pids=[int(pid)])
            self.workers.append(w)
            out.append(w)
        return out

    def start(self, wid: str, pool: str) -> RayWorker:
        return self.start_many([(wid, pool)])[0]

    def submit(self, worker: RayWorker, task: dict[str, Any]) -> None:
        worker.busy = True
        worker.ref = worker.actor.run.remote(task)

    def wait(self, timeout: float) -> list[tuple[RayWorker, Any]]:
        ray = self._ray
        busy = {w.ref: w for w in self.workers if w.busy}
        if not busy:
            time.sleep(min(timeout, 0.05))
            return []
        ready, _ = ray.wait(list(busy), num_returns=1, timeout=timeout)
        out = []
        for ref in ready:
            w = busy[ref]
            w.busy, w.ref = False, None
            try:
                out.append((w, ray.get(ref)))
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError, ray.exceptions.ObjectLostError):
                out.append((w, LOST))
            except ray.exceptions.RayError as exc:  # anything else Ray reports: this task failed
                out.append(
                    (
                        w,
                        {
                            "ok": False,
                            "kind": "crash",
                            "error": f"Ray: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
                        },
                    )
                )
        return out

    def restart(self, worker: RayWorker) -> RayWorker:
        try:
            self._ray.kill(worker.actor, no_restart=True)
        except Exception:  # already gone
            pass
        self.workers.remove(worker)
        fresh = self.start(worker.id, worker.pool)
        fresh.pids = worker.pids + fresh.pids
        return fresh

    def stop(self) -> None:
        for w in self.workers:
            try:
                self._ray.kill(w.actor, no_restart=True)
            except Exception:
                pass
        self.workers = []
        if self._owns:
            self._ray.shutdown()
