"""`vggtface bench pipeline`: seconds per stage across view counts, store costs, whole-run wall time.

    vggtface bench pipeline [--views 8 16 32 64] [--repeat 3] [--runs 3]
        [--inputs imported|oracle] [--template flame-face|procedural] [--level typical]
        [--solve ceres-topba] [--detail 16] [--out /tmp/vggtface-bench-pipeline]

For every view count a synthetic capture (FLAME template with ``VGGTFACE_SHARED``) goes
through the pipeline up to the mesh. ``--inputs imported`` (default) writes its observations
(family ``blobs``, level typical) in the official layout and reads them back through
``frames=folder``, ``geometry=npz``, ``uv=folder`` as a user imports the official scripts'
outputs; ``--inputs oracle`` uses the oracle plugins (``--level``). Printed:

- for the ``--detail`` view count, per artifact: run, write and read seconds and the size on
  disk (the store's codecs and the point map recomputed on read);
- per view count: the median of ``--repeat`` runs of each geometry-half stage (tracks
  through mesh, forced re-runs), their sum, the median wall time of ``--runs`` whole
  ``vggtface run``s in new processes on new workspaces (imports and start-up included, the
  template from the user cache, which a first untimed run fills), a fully cached re-run, and
  the workspace size (file bytes; disk blocks in brackets).

The machine's load average and speed are printed with the tables: a shared machine's speed
drifts, so each row carries ``speed s``, the seconds of a fixed pure-Python and numpy workload
taken just before it (compare rows whose speed agrees). The project's own modules are
byte-compiled first (``compileall``), as every run after a user's first finds them: with
``PYTHONDONTWRITEBYTECODE=1`` each new process would otherwise compile them again.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import vggtface
import vggtface.plugins
import vggtface.stages
from vggtface.artifacts import Workspace
from vggtface.demo import _template_config, demo_config, errors_mm, make_synthetic_capture
from vggtface.pipeline import Pipeline
from vggtface.plugin import Result
from vggtface.synth import load_capture
from vggtface.synth.families import write_layout

HALF = ["tracks", "fusion", "solve", "mesh"]


def _du(path: Path) -> tuple[int, int]:
    """(file bytes, disk bytes) below ``path``."""
    files = [f.stat() for f in path.rglob("*") if f.is_file()]
    return sum(s.st_size for s in files), sum(s.st_blocks * 512 for s in files)


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _speed() -> float:
    """Seconds of a fixed workload (a pure-Python loop and numpy matrix products, one thread's
    worth each): the machine's speed at this moment, best of three."""
    x = np.random.default_rng(0).random((400, 400))
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        total = 0
        for i in range(1_500_000):
            total += i
        for _ in range(20):
            x @ x
        best = min(best, time.perf_counter() - t)
    return best


def _byte_compile() -> None:
    """Byte-compile the project's modules (vggtface, its plugins and stages) in place."""
    import compileall

    for folder in {
        Path(vggtface.__file__).parent,
        *map(Path, vggtface.plugins.__path__),
        *map(Path, vggtface.stages.__path__),
    }:
        compileall.compile_dir(str(folder), quiet=1)


def _config(args, capture: Path, layout: Path | None) -> dict:
    template = _template_config(args.template, args.template_sets)
    if layout is None:
        return demo_config(capture, template, args.level, 0, [f"solve={args.solve}"])
    return {
        "template": template,
        "frames": {"plugin": "folder", "input": str(layout), "views": 0},
        "geometry": {"plugin": "npz", "path": str(layout / "vggt_pred.npz"), "pixel_centers": "half"},
        "uv": {"plugin": "folder", "path": str(layout)},
        "solve": {"plugin": args.solve},
    }


def _cli(cfg: dict, workspace: Path, env: dict) -> tuple[float, subprocess.CompletedProcess]:
    """Wall seconds of ``vggtface run ... --until mesh`` in a new process."""
    cmd = [
        sys.executable,
        "-m",
        "vggtface",
        "run",
        str(cfg["frames"]["input"]),
        "-w",
        str(workspace),
        "--until",
        "mesh",
    ]
    for stage, entry in cfg.items():
        cmd += ["--set", f"{stage}={entry['plugin']}"]
        cmd += [x for k, v in entry.items() if k not in ("plugin", "input") for x in ("--set", f"{stage}.{k}={v}")]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    return time.perf_counter() - t, proc


def _detail(outcomes, out: Path) -> list[tuple]:
    """Per artifact: run s, write s (again, to a scratch store), read s (every array), size."""
    rows = []
    for o in outcomes:
        art = o.artifact
        t = time.perf_counter()
        arrays = {name: art[name] for name in art.names()}
        read_s = time.perf_counter() - t
        files = {name: art.read_file(name) for name in art.files()}
        derived = [n for n in arrays if art.recomputed(n)]
        scratch = Workspace(out / "scratch")
        t = time.perf_counter()
        with scratch.begin(o.stage, o.fingerprint, dict(art.attrs)) as pending:
            pending.write(Result(arrays=arrays, files=files, derived=tuple(derived)), {})  # as the plugin claims them
            pending.commit()
        write_s = time.perf_counter() - t
        size, disk = _du(Path(art.path))
        rows.append((o.stage, o.plugin, o.seconds, write_s, read_s, size, disk, derived))
    shutil.rmtree(out / "scratch", ignore_errors=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vggtface bench pipeline", description=__doc__.splitlines()[0])
    ap.add_argument("--template", default="flame-face")
    ap.add_argument("--views", type=int, nargs="+", default=[8, 16, 32, 64])
    ap.add_argument("--inputs", choices=["imported", "oracle"], default="imported")
    ap.add_argument("--level", default="typical", help="oracle noise level (--inputs oracle)")
    ap.add_argument("--solve", default="ceres-topba")
    ap.add_argument("--out", default="/tmp/vggtface-bench-pipeline")
    ap.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="runs of the geometry half (the first run, then forced re-runs) whose median is reported",
    )
    ap.add_argument(
        "--runs",
        type=int,
        default=3,
        help="timed whole `vggtface run`s (new process, new workspace) whose median is reported; 0: none",
    )
    ap.add_argument("--detail", type=int, default=16, help="the view count whose per-artifact table is printed")
    args = ap.parse_args(argv)

    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    args.template_sets = []
    if args.template == "flame-face" and os.environ.get("VGGTFACE_SHARED"):
        base = Path(os.environ["VGGTFACE_SHARED"]) / "data" / "flame_face"
        args.template_sets = [f"template.path={base / 'flame_face_template.ply'}"]
    env = dict(os.environ, VGGTFACE_QUIET="1", VGGTFACE_CACHE=str(out / "user-cache"))
    os.environ["VGGTFACE_CACHE"] = env["VGGTFACE_CACHE"]  # the in-process runs share the bench's cache

    if args.runs > 0:
        _byte_compile()
    summary = []
    for views in args.views:
        speed = _speed()
        capture = make_synthetic_capture(
            out / f"capture-{views}", template=args.template, template_sets=args.template_sets, views=views, seed=0
        )
        layout = None
        if args.inputs == "imported":
            layout = write_layout(out / f"official-{views}", load_capture(capture), "blobs", "typical", 0)
        cfg = _config(args, capture, layout)
        pipe = Pipeline(out / f"workspace-{views}", cfg)
        outcomes = pipe.run(["mesh"])
        ws = pipe.workspace
        runs: dict[str, list[float]] = {o.stage: [o.seconds] for o in outcomes if o.stage in HALF}
        for _ in range(max(args.repeat - 1, 0)):
            for o in pipe.run(["mesh"], force={"tracks"}):
                if o.stage in runs:
                    runs[o.stage].append(o.seconds)
        med = {st: statistics.median(runs[st]) for st in HALF}
        errs = errors_mm(ws, capture)
        if views == args.detail:
            rows = _detail(outcomes, out)
            print(f"\n{views} views ({args.inputs} inputs, {args.template}), per artifact; load average {_load()}")
            print(
                f"{'stage':<10}{'plugin':<18}{'run s':>8}{'write s':>9}{'read s':>8}{'size MB':>9}{'disk MB':>9}  "
                "recomputed on read"
            )
            for stage, plugin, run_s, write_s, read_s, size, disk, derived in rows:
                print(
                    f"{stage:<10}{plugin:<18}{run_s:>8.3f}{write_s:>9.3f}{read_s:>8.3f}"
                    f"{size / 1e6:>9.2f}{disk / 1e6:>9.2f}  {', '.join(derived)}"
                )
            print("errors (mm): " + ", ".join(f"{k} {v:.3f}" for k, v in errs.items()))
        wall, first, cached_s = [], float("nan"), float("nan")
        if args.runs > 0:
            first, proc = _cli(cfg, out / f"cli-{views}-warm", env)  # fills the user cache (template)
            if proc.returncode != 0:
                print(proc.stdout + proc.stderr, file=sys.stderr)
                return 1
            for r in range(args.runs):
                sec, proc = _cli(cfg, out / f"cli-{views}-{r}", env)
                wall.append(sec)
            cached_s, proc = _cli(cfg, out / f"cli-{views}-0", env)
            if proc.returncode != 0 or proc.stdout.count("cached") < len(outcomes):
                print(f"the re-run at {views} views was not fully cached:\n{proc.stdout}{proc.stderr}", file=sys.stderr)
        size, disk = _du(Path(ws.root))
        summary.append((views, med, wall, first, cached_s, size, disk, speed))
        for r in range(args.runs):
            shutil.rmtree(out / f"cli-{views}-{r}", ignore_errors=True)
        _table(args, summary)
    return 0


def _table(args, summary: list[tuple]) -> None:
    """The per-view-count table (printed again after every view count, so a cut run keeps its rows)."""
    print(
        f"\ngeometry half (median of {args.repeat}) and whole runs (median of {args.runs}), {args.inputs} inputs, "
        f"seconds; load average {_load()}"
    )
    head = (
        "| views | " + " | ".join(HALF) + " | half | whole run | first run | cached re-run | workspace MB | speed s |"
    )
    print(head)
    print("|" + " --- |" * (head.count("|") - 1))
    for views, med, wall, first, cached_s, size, disk, speed in summary:
        whole = f"{statistics.median(wall):.2f}" if wall else "-"
        print(
            f"| {views} | "
            + " | ".join(f"{med[st]:.3f}" for st in HALF)
            + f" | {sum(med.values()):.3f} | {whole} | {first:.2f} | {cached_s:.2f} "
            f"| {size / 1e6:.1f} ({disk / 1e6:.1f}) | {speed:.3f} |",
            flush=True,
        )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
