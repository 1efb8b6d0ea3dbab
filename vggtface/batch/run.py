"""The batch scheduler: captures through phases, phases onto pools of long-lived workers.

Each capture goes through the phases of :func:`vggtface.batch.plan.phases` one after another
(one writer per workspace); different captures overlap, so the model workers take capture k+1
while a CPU worker solves capture k. A CPU worker prefers finishing a capture already under
way, except when the first model pool has no capture waiting (then it prepares the next one).

Failures stay with their capture: a bad input, a bad setting or a plugin error fails that
capture with its sentence and the others go on; a worker process that dies (killed, out of
memory) is replaced, the lock its capture held is released, and the task runs again on the
fresh worker, at most ``retries`` more times. What a dead worker left half-written is a
``.tmp-`` store nothing reads (the store rules of :mod:`vggtface.artifacts`).
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from vggtface.artifacts import LOCK_NAME, Workspace
from vggtface.batch.captures import Capture, dedupe, normalise, workspace_url
from vggtface.batch.local import LocalBackend
from vggtface.batch.plan import CPU_POOL, Phase, phases, pools
from vggtface.batch.ray_executor import RayBackend
from vggtface.batch.summary import BatchSummary, write_csv
from vggtface.config import load_toml, merge, parse_overrides
from vggtface.pipeline import validate_config
from vggtface.errors import UserError
from vggtface.stages import ORDER

BatchEvent = Callable[[str, dict], None]
"""``on_event(kind, info)``: kind is ``start`` (captures, phases, workers, executor, root, notes: a
line per capture left out as a duplicate),
``dispatch`` (capture, phase, worker, pid), ``phase`` (capture, phase, answer), ``retry``
(capture, phase, worker, reason), ``capture`` (its summary row) or ``end`` (summary)."""


@dataclass
class _State:
    cap: Capture
    url: str
    index: int
    overrides: dict
    phase: int = 0
    lost: int = 0
    config: dict | None = None
    stages: dict[str, dict] = field(default_factory=dict)
    facts: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    started: float | None = None
    done: bool = False
    error: str = ""


def _overrides(base: Mapping[str, Any], cap: Capture) -> dict:
    cfg = merge(dict(base), parse_overrides(cap.sets))
    return merge(cfg, {"frames": {"input": cap.input}})


def _row(st: _State, status: str, seconds: float) -> dict[str, Any]:
    row: dict[str, Any] = {
        "name": st.cap.name,
        "status": status,
        "attempts": st.lost + 1,
        "seconds": round(seconds, 3),
        "ran": " ".join(s for s in ORDER if st.stages.get(s, {}).get("status") == "ran"),
        "rmse_px": st.facts.get("rmse_px"),
        "warnings": " | ".join(dict.fromkeys(st.warnings)),
        "mesh": st.facts.get("mesh", ""),
        "workspace": st.url,
        "input": st.cap.input,
        "error": st.error,
    }
    for s in ORDER:
        info = st.stages.get(s)
        row[f"s_{s}"] = None if info is None else round(float(info["seconds"]), 4)
    return row


def _release_lock(url: str, pid: int) -> None:
    """Remove the workspace lock if the dead worker ``pid`` held it (so the retry can take it,
    also when the worker ran on another host of a cluster)."""
    try:
        ws = Workspace(url)
        path = f"{ws.root}/{LOCK_NAME}"
        holder = json.loads(ws.fs.cat_file(path))
        if int(holder.get("pid", -1)) == pid:
            ws.fs.rm(path)
    except (FileNotFoundError, OSError, ValueError, UserError):
        pass


def _backend(executor: str, address: str | None, model_gpus: float | None):
    if executor == "local":
        if address:
            raise UserError("--address is for --executor ray; the local executor runs on this machine.")

        return LocalBackend()
    if executor == "ray":
        return RayBackend(address=address, model_gpus=model_gpus)
    raise UserError(f"--executor {executor}: use local or ray.")


def run_batch(
    captures: Iterable[Capture | str],
    root: str | Path,
    *,
    config: Mapping[str, Any] | str | Path | None = None,
    sets: Iterable[str] = (),
    executor: str = "local",
    address: str | None = None,
    workers: Mapping[str, int] | None = None,
    model_gpus: float | None = None,
    retries: int = 2,
    until: str | None = None,
    on_event: BatchEvent | None = None,
) -> BatchSummary:
    """Reconstruct many captures, one workspace each (``ROOT/<name>``), and return the summary.

    ``captures``: :class:`Capture` items (or input paths) — folders of photos, videos or URLs.
    ``root``: a local folder or any fsspec URL (``s3://bucket/prefix``, ``gs://`` ...).
    ``config``: a configuration mapping or a TOML file; ``sets``: ``stage.param=value``
    overrides for every capture (a capture's own ``sets`` come after). Each workspace starts
    from its config.json as ``vggtface run`` does, so a capture done here is a cache hit for
    ``vggtface run`` with the same settings and vice versa.
    ``executor``: ``local`` (processes on this machine) or ``ray`` (actors; ``address`` of a
    running cluster, else the initialised or a new local one). ``workers``: pool -> count
    (pools ``geometry``, ``uv``, ``cpu``; default from the resources). ``model_gpus``: GPUs
    declared per model worker (Ray; default: a share of one GPU, 0 without GPUs).
    ``retries``: how many times a capture whose worker died is run again. ``until``: last stage.
    The same input with the same settings given twice is computed once (the first capture's
    name; the ``start`` event's ``notes`` say so).
    The summary is also written to ``ROOT/batch.csv`` as captures finish.
    """
    start = time.perf_counter()
    caps, duplicates = dedupe(normalise(captures))
    if not caps:
        raise UserError("The batch has no capture; give capture folders, videos or a manifest.")
    if retries < 0:
        raise UserError(f"--retries {retries}: give 0 or more.")
    if isinstance(config, (str, Path)):
        base = load_toml(config)
    else:
        base = merge({}, dict(config or {}))
    base = merge(base, parse_overrides(list(sets)))
    plan: list[Phase] = phases(until)
    for cap in caps:  # a broken per-capture --set is a user error of the manifest: say so up front
        try:
            validate_config(merge(base, parse_overrides(cap.sets)))
        except UserError as exc:
            raise UserError(f"Capture {cap.name}: {exc}") from None
    root = str(root)
    root_url = root if "://" in root else str(Path(root).expanduser().resolve())
    import fsspec

    fs, rpath = fsspec.core.url_to_fs(root_url)
    if fs.exists(rpath) and not fs.isdir(rpath):
        raise UserError(f"The batch root {root} is a file; give a folder or URL to -w.")
    fs.makedirs(rpath, exist_ok=True)

    states = [_State(cap, workspace_url(root_url, cap.name), i, _overrides(base, cap)) for i, cap in enumerate(caps)]
    backend = _backend(executor, address, model_gpus)
    summary = BatchSummary(root=root_url, executor=backend.name)
    emit = on_event or (lambda kind, info: None)
    try:
        used = pools(plan)
        counts = backend.default_workers(used)
        for pool, n in (workers or {}).items():
            if pool in counts:
                counts[pool] = int(n)
        if hasattr(backend, "check"):
            backend.check(counts)
        specs = [(f"{pool}-{i}", pool) for pool in used for i in range(counts[pool])]
        if hasattr(backend, "start_many"):
            handles = backend.start_many(specs)
        else:
            handles = [backend.start(wid, pool) for wid, pool in specs]
        info: dict[str, dict[str, Any]] = {
            h.id: {"id": h.id, "pool": h.pool, "pids": [h.pid], "tasks": 0, "loads": {}, "start_seconds": None}
            for h in handles
        }
        emit(
            "start",
            {
                "captures": [c.name for c in caps],
                "phases": [p.name for p in plan],
                "workers": counts,
                "executor": backend.describe(),
                "root": root_url,
                "notes": duplicates,
            },
        )
        idle: dict[str, deque] = {p: deque(h for h in handles if h.pool == p) for p in used}
        ready: dict[str, list[_State]] = {p: [] for p in used}
        for st in states:
            ready[plan[0].pool].append(st)
        running: dict[str, tuple[_State, float]] = {}
        remaining = len(states)
        rows: list[dict[str, Any]] = []

        def finish(st: _State, status: str) -> None:
            nonlocal remaining
            st.done = True
            remaining -= 1
            row = _row(st, status, time.perf_counter() - (st.started or start))
            rows.append(row)
            summary.rows.append(row)
            write_csv(root_url, sorted(rows, key=lambda r: [s.cap.name for s in states].index(r["name"])))
            emit("capture", row)

        def pick(pool: str) -> _State | None:
            queue = ready[pool]
            if not queue:
                return None
            if pool != CPU_POOL:
                return queue.pop(0)
            first_model = next((p for p in used if p != CPU_POOL), None)
            early = min(queue, key=lambda s: (s.phase, s.index))
            late = max(queue, key=lambda s: (s.phase, -s.index))
            if first_model is not None and early.phase == 0:
                feeding = len(ready[first_model]) + sum(
                    1 for w, (s, _) in running.items() if s.phase < len(plan) and plan[s.phase].pool == first_model
                )
                if feeding <= counts.get(first_model, 1):  # keep one capture waiting per model pool
                    queue.remove(early)
                    return early
            queue.remove(late)
            return late

        def task_for(st: _State) -> dict[str, Any]:
            ph = plan[st.phase]
            task = {"capture": st.cap.name, "workspace": st.url, "phase": ph.name, "stages": list(ph.stages)}
            if st.config is None:
                task["overrides"] = st.overrides
            else:
                task["config"] = st.config
            return task

        while remaining:
            for pool in used:
                while idle[pool] and ready[pool]:
                    st = pick(pool)
                    h = idle[pool].popleft()
                    if st.started is None:
                        st.started = time.perf_counter()
                    backend.submit(h, task_for(st))
                    running[h.id] = (st, time.perf_counter() - start)
                    emit(
                        "dispatch", {"capture": st.cap.name, "phase": plan[st.phase].name, "worker": h.id, "pid": h.pid}
                    )
            for h, answer in backend.wait(0.5):
                st, t_start = running.pop(h.id)
                ph = plan[st.phase]
                now = time.perf_counter() - start
                w = info[h.id]
                if h.ready_seconds is not None and w["start_seconds"] is None:
                    w["start_seconds"] = round(h.ready_seconds, 3)
                if answer == "lost":
                    fresh = backend.restart(h)
                    w["pids"].append(fresh.pid)
                    idle[h.pool].append(fresh)
                    _release_lock(st.url, h.pid)
                    st.lost += 1
                    summary.timeline.append(
                        {
                            "capture": st.cap.name,
                            "phase": ph.name,
                            "pool": ph.pool,
                            "worker": h.id,
                            "start": t_start,
                            "end": now,
                            "worker_seconds": None,
                            "lost": True,
                        }
                    )
                    if st.lost > retries:
                        st.error = (
                            f"the worker running its {ph.name} phase ({', '.join(ph.stages)}) was lost {st.lost} times "
                            f"(killed or out of memory); nothing it left is trusted, re-run the batch to try again."
                        )
                        finish(st, "failed")
                    else:
                        emit(
                            "retry", {"capture": st.cap.name, "phase": ph.name, "worker": h.id, "reason": "worker lost"}
                        )
                        ready[h.pool].append(st)
                    continue
                idle[h.pool].append(h)
                w["tasks"] += 1
                loads = answer.get("loads") or {}
                w.setdefault("_loads_by_pid", {})[answer.get("pid", h.pid)] = loads
                w["loads"] = {
                    k: sum(d.get(k, 0) for d in w["_loads_by_pid"].values())
                    for k in {k for d in w["_loads_by_pid"].values() for k in d}
                }
                summary.timeline.append(
                    {
                        "capture": st.cap.name,
                        "phase": ph.name,
                        "pool": ph.pool,
                        "worker": h.id,
                        "start": t_start,
                        "end": now,
                        "worker_seconds": answer.get("seconds"),
                        "cpu_seconds": answer.get("cpu_seconds"),
                    }
                )
                emit("phase", {"capture": st.cap.name, "phase": ph.name, "answer": answer})
                st.warnings.extend(answer.get("warnings") or [])
                if not answer.get("ok"):
                    st.error = answer.get("error", "failed")
                    finish(st, "failed")
                    continue
                if st.config is None:
                    st.config = answer.get("config")
                for o in answer.get("outcomes", []):
                    st.stages[o["stage"]] = o
                for key in ("rmse_px", "solve_warnings", "mesh"):
                    if key in answer:
                        st.facts[key] = answer[key]
                st.phase += 1
                if st.phase >= len(plan):
                    ran = any(o.get("status") == "ran" for o in st.stages.values())
                    finish(st, "done" if ran else "cached")
                else:
                    ready[plan[st.phase].pool].append(st)
        for w in info.values():
            w.pop("_loads_by_pid", None)
        summary.workers = list(info.values())
    finally:
        backend.stop()
    order = [c.name for c in caps]
    summary.rows.sort(key=lambda r: order.index(r["name"]))
    summary.seconds = time.perf_counter() - start
    emit("end", {"summary": summary})
    return summary
