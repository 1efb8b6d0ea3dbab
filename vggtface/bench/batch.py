"""`vggtface bench batch`: a loop of `vggtface run` against `vggtface batch` (local and Ray executors).

    vggtface bench batch [--captures 8] [--views 16] [--size 256] [--executors loop,local,ray]
                         [--geometry vggt-tiny|oracle] [--image-size 224] [--out DIR]

Synthesises N captures (procedural template, coarse), then reconstructs them from scratch
(fresh roots) three ways and prints one table:

- loop: one `vggtface run` process per capture, one after another (what the official scripts do);
- local / ray: `vggtface batch` with that executor (default worker counts).

With ``--geometry vggt-tiny`` (default) the geometry stage runs the tiny VGGT preset with random
weights on CPU, standing in for the GPU stage (the solve is told to accept its arbitrary
geometry: ``solve.max_reproj_error=1e6``, ``solve.min_inliers=1``); uv is the oracle.

Columns: wall seconds, captures per minute, speed-up over the loop, CPU seconds used (the loop's
and the local workers' processes in full; Ray: the tasks' CPU time, without the actors'
start-up), failed captures, per-capture overhead
(worker start-up / N, and per task the scheduler's round trip minus the task's own time in the
worker: scheduling and result traffic, plus the runner's cache checks and store writes = the
task's time minus its stages' compute seconds), and the overlap: the share of model-worker
busy time (geometry, uv) during which a CPU worker ran a ``finish`` phase (tracks .. mesh).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vggtface.batch import run_batch
from vggtface.demo import make_synthetic_capture
from vggtface.plugins.vggt.config import PRESETS


def _tiny_checkpoint(path: Path) -> Path:
    """The tiny VGGT preset with random weights and a camera head that gives sane cameras."""
    import torch
    from safetensors.torch import save_file

    from vggtface.plugins.vggt.model import build_model, init_random_

    model = init_random_(build_model(PRESETS["tiny"], point_head=False), seed=7)
    with torch.no_grad():  # near-identity poses, a field of view of about 1 rad after the 4 refinements
        fc2 = model.camera_head.pose_branch.fc2
        fc2.weight.mul_(0.01)
        fc2.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25, 0.25, 0.25]))
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    return path


def _cpu_since(before) -> float:
    """CPU seconds (user + system) of the finished child processes since ``before``."""
    now = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (now.ru_utime - before.ru_utime) + (now.ru_stime - before.ru_stime)


def _intervals_union(spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def overlap_share(timeline: list[dict]) -> float:
    """Share of the model workers' busy time during which some finish phase was running."""
    model = [(t["start"], t["end"]) for t in timeline if t["pool"] != "cpu"]
    finish = _intervals_union([(t["start"], t["end"]) for t in timeline if t["phase"] == "finish"])
    total = sum(b - a for a, b in model)
    if total <= 0:
        return 0.0
    both = 0.0
    for a, b in model:
        for c, d in finish:
            both += max(0.0, min(b, d) - max(a, c))
    return both / total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vggtface bench batch", description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=8)
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--executors", default="loop,local,ray")
    ap.add_argument("--geometry", choices=("vggt-tiny", "oracle"), default="vggt-tiny")
    ap.add_argument("--image-size", type=int, default=224, help="VGGT input size (multiple of 14)")
    ap.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    args = ap.parse_args(argv)

    work = Path(args.out or tempfile.mkdtemp(prefix="vggtface-bench-batch-"))
    work.mkdir(parents=True, exist_ok=True)
    sets = ["template=procedural", "template.subdivision=0", "uv=oracle"]
    if args.geometry == "oracle":
        sets += ["geometry=oracle"]
    else:
        ckpt = _tiny_checkpoint(work / "vggt-tiny.safetensors")
        sets += [
            f"geometry.weights={ckpt}",
            "geometry.preset=tiny",
            "geometry.device=cpu",
            f"geometry.image_size={args.image_size}",
            "solve.max_reproj_error=1e6",
            "solve.min_inliers=1",
        ]
    caps = []
    t0 = time.perf_counter()
    for i in range(args.captures):
        folder = work / "captures" / f"s{i:02d}"
        if not (folder / "synthetic.npz").exists():
            make_synthetic_capture(
                folder, views=args.views, size=args.size, seed=i + 1, template_sets=["template.subdivision=0"]
            )
        caps.append(folder)
    print(
        f"{args.captures} captures x {args.views} views at {args.size} px made in {time.perf_counter() - t0:.1f} s; "
        f"geometry={args.geometry}; {os.cpu_count()} cores",
        flush=True,
    )

    rows = []
    for name in [e.strip() for e in args.executors.split(",") if e.strip()]:
        root = work / f"root-{name}-{int(time.time())}"
        start = time.perf_counter()
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        if name == "loop":
            failed = 0
            for folder in caps:
                cmd = [
                    sys.executable,
                    "-m",
                    "vggtface",
                    "run",
                    str(folder),
                    "-w",
                    str(root / folder.name),
                    "--until",
                    "mesh",
                ]
                for s in sets:
                    cmd += ["--set", s]
                proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "VGGTFACE_QUIET": "1"})
                failed += proc.returncode != 0
            wall = time.perf_counter() - start
            rows.append(
                {
                    "executor": "loop of run",
                    "wall": wall,
                    "failed": failed,
                    "startup": None,
                    "sched": None,
                    "runner": None,
                    "overlap": None,
                    "cpu": _cpu_since(kids),
                }
            )
        else:
            summary = run_batch([str(c) for c in caps], root, sets=sets, executor=name, until="mesh")
            wall = time.perf_counter() - start
            tasks = [t for t in summary.timeline if t.get("worker_seconds") is not None]
            sched = sum((t["end"] - t["start"]) - t["worker_seconds"] for t in tasks) / len(caps)
            compute = sum(float(r.get(f"s_{s}") or 0.0) for r in summary.rows for s in r.get("ran", "").split())
            runner = (sum(t["worker_seconds"] for t in tasks) - compute) / len(caps)
            startup = max((w["start_seconds"] or 0.0) for w in summary.workers)
            rows.append(
                {
                    "executor": f"batch --executor {name}",
                    "wall": wall,
                    "failed": len(summary.failed),
                    "startup": startup / len(caps),
                    "sched": sched,
                    "runner": runner,
                    "overlap": overlap_share(summary.timeline),
                    # local: every worker process is our child (start-up included); Ray: the tasks' CPU only
                    "cpu": _cpu_since(kids) if name == "local" else sum(t.get("cpu_seconds") or 0.0 for t in tasks),
                }
            )
        print(f"  {rows[-1]['executor']}: {wall:.1f} s", flush=True)

    loop = next((r["wall"] for r in rows if r["executor"] == "loop of run"), None)
    fmt = lambda v, f: "" if v is None else f.format(v)  # noqa: E731
    print(
        f"\n{'executor':<24}{'wall s':>8}{'capt/min':>9}{'speed-up':>9}{'cpu s':>8}{'failed':>7}"
        f"{'start/capt s':>13}{'sched/capt s':>13}{'runner/capt s':>14}{'model||solve':>13}"
    )
    for r in rows:
        print(
            f"{r['executor']:<24}{r['wall']:8.1f}{60 * args.captures / r['wall']:9.2f}"
            f"{fmt(loop and loop / r['wall'], '{:8.2f}x'):>9}"
            f"{fmt(r['cpu'], '{:.0f}'):>8}{r['failed']:>7}{fmt(r['startup'], '{:.2f}'):>13}"
            f"{fmt(r['sched'], '{:.3f}'):>13}{fmt(r['runner'], '{:.2f}'):>14}"
            f"{fmt(r['overlap'], '{:.0%}'):>13}"
        )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
