"""What a batch worker does with one task: run one phase (a few stages) of one capture.

A task runs the ordinary runner, ``Pipeline(workspace, config).run(stages)``, so caching,
fingerprints, the workspace lock and the atomic stores are exactly those of ``vggtface run``.
Workers are long-lived (a process of the local executor, or a Ray actor): the model plugins
keep their networks in :mod:`vggtface.model_cache`, so a worker loads each model once and
reports its load counts with every answer.

Tasks and answers are plain dicts (picklable, JSON-like):

task: ``capture``, ``workspace`` (URL), ``phase``, ``stages`` (list), and either ``config``
(the capture's whole configuration, for every phase after the first) or ``overrides`` (the
batch's and the capture's settings, merged onto the workspace's config.json by the first
phase exactly as ``vggtface run`` does, the plugins' suggestions included: :mod:`vggtface.suggestions`).

answer: ``ok``, ``outcomes`` (stage, plugin, fingerprint, status ran/cached, seconds),
``config``, ``warnings``, ``pid``, ``loads`` (kind -> loads in this process), ``seconds``
(wall time of the task in the worker), ``cpu_seconds`` (CPU time of the worker process, all
threads, during the task), ``solve`` / ``mesh`` facts when those stages ran or
were read; or ``ok: False`` with ``error`` (one sentence) and ``kind`` ("user" for a bad
input or setting, "crash" for anything else).
"""

from __future__ import annotations

import os
import time
import traceback
from typing import Any

from vggtface.artifacts import Workspace
from vggtface.errors import UserError
from vggtface.model_cache import load_counts
from vggtface.pipeline import CONFIG_FILE, Pipeline
from vggtface.suggestions import with_suggestions


def _facts(outcomes) -> dict[str, Any]:
    """Reprojection RMSE and warnings of the solve, and the mesh file, from the outcomes."""
    out: dict[str, Any] = {}
    for o in outcomes:
        if o.stage == "solve":
            report = o.artifact.attrs.get("report") or {}
            rmse = (report.get("rmse_px") or {}).get("after") if isinstance(report, dict) else None
            out["rmse_px"] = None if rmse is None else float(rmse)
            out["solve_warnings"] = list(o.artifact.attrs.get("warnings") or [])
        if o.stage == "mesh":
            files = [n for n in o.artifact.files() if n.startswith("mesh.")]
            name = "mesh.ply" if "mesh.ply" in files else (files[0] if files else None)
            out["mesh"] = o.artifact.file_path(name) if name else ""
    return out


def run_phase(task: dict[str, Any]) -> dict[str, Any]:
    """Run one task (see the module docstring); never raises for a failing stage."""
    start, cpu0 = time.perf_counter(), time.process_time()
    warnings: list[str] = []

    def on_event(stage: str, outcome, message: str) -> None:
        if outcome is None and message.startswith("warning:"):
            warnings.append(message[len("warning:"):].strip())

    base = {"pid": os.getpid(), "capture": task.get("capture"), "phase": task.get("phase")}
    try:
        ws = Workspace(task["workspace"])
        if task.get("config") is not None:
            pipe = Pipeline(ws, task["config"], on_event=on_event)
        else:  # the first phase: the workspace's config.json, then the settings, as `vggtface run` layers them
            saved = ws.read_json(CONFIG_FILE) if ws.exists() else None
            overrides = with_suggestions(task.get("overrides") or {}, saved)
            pipe = Pipeline.from_workspace(ws, overrides, on_event=on_event)
        stages = list(task["stages"])
        outcomes = pipe.run(stages)
        mine = [o for o in outcomes if o.stage in stages or o.status == "ran"]
        return {
            **base,
            "ok": True,
            "outcomes": [
                {
                    "stage": o.stage,
                    "plugin": o.plugin,
                    "fingerprint": o.fingerprint,
                    "status": o.status,
                    "seconds": float(o.seconds),
                }
                for o in mine
            ],
            "config": pipe.config,
            "warnings": warnings,
            "loads": load_counts(),
            "seconds": time.perf_counter() - start,
            "cpu_seconds": time.process_time() - cpu0,
            **_facts(mine),
        }
    except UserError as exc:
        return {
            **base,
            "ok": False,
            "kind": "user",
            "error": str(exc),
            "warnings": warnings,
            "loads": load_counts(),
            "seconds": time.perf_counter() - start,
        }
    except Exception as exc:  # a plugin bug: reported for this capture, the batch goes on
        last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" at {os.path.basename(last.filename)}:{last.lineno}" if last else ""
        return {
            **base,
            "ok": False,
            "kind": "crash",
            "error": f"{type(exc).__name__}: {exc}{where}",
            "warnings": warnings,
            "loads": load_counts(),
            "seconds": time.perf_counter() - start,
        }


def serve(conn) -> None:
    """The loop of a local worker process: receive a task, send its answer; ``None`` ends it."""
    os.environ.setdefault("VGGTFACE_QUIET", "1")
    conn.send({"ready": True, "pid": os.getpid(), "time": time.time()})
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        conn.send(run_phase(task))
