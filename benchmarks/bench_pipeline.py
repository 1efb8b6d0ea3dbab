"""Pipeline benchmark: seconds per stage, store overhead, cached re-run, workspace size, errors.

    python benchmarks/bench_pipeline.py [--template flame-face|procedural] [--views 16]
        [--level typical] [--solve ceres-topba] [--out /tmp/vggtface-bench-pipeline] [--repeat 3]

Runs the synthetic capture through the whole pipeline (oracle backbone and UV, real geometry
stages), then measures for every artifact the time to write it again to a fresh store and to
read all its arrays back, the median of ``--repeat`` forced re-runs of the geometry half
(tracks through mesh), then a fully cached re-run of the pipeline through the CLI (a new
process, as a user would run it), and prints a table.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path


def _du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--template", default="flame-face")
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--level", default="typical")
    ap.add_argument("--solve", default="ceres-topba")
    ap.add_argument("--out", default="/tmp/vggtface-bench-pipeline")
    ap.add_argument("--repeat", type=int, default=3, help="re-runs of the geometry half (tracks..mesh, forced) whose median is reported")
    args = ap.parse_args(argv)

    from vggtface.artifacts import Workspace
    from vggtface.demo import demo_config, errors_mm, make_synthetic_capture
    from vggtface.pipeline import Pipeline
    from vggtface.plugin import Result
    from vggtface.stages import ORDER

    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    template_sets = []
    if args.template == "flame-face" and os.environ.get("VGGTFACE_SHARED"):
        base = Path(os.environ["VGGTFACE_SHARED"]) / "data" / "flame_face"
        template_sets = [f"template.path={base / 'flame_face_template.ply'}"]
    t0 = time.perf_counter()
    capture = make_synthetic_capture(out / "capture", template=args.template, template_sets=template_sets, views=args.views, seed=0)
    synth_s = time.perf_counter() - t0
    from vggtface.demo import _template_config

    cfg = demo_config(capture, _template_config(args.template, template_sets), args.level, 0, [f"solve={args.solve}"])
    pipe = Pipeline(out / "workspace", cfg)
    outcomes = pipe.run()
    ws = pipe.workspace

    rows = []
    for o in outcomes:
        art = o.artifact
        t = time.perf_counter()
        arrays = {name: art[name] for name in art.names()}
        read_s = time.perf_counter() - t
        files = {name: art.read_file(name) for name in art.files()}
        scratch = Workspace(out / "scratch")
        t = time.perf_counter()
        with scratch.begin(o.stage, o.fingerprint, dict(art.attrs)) as pending:
            pending.write(Result(arrays=arrays, files=files), {})
            pending.commit()
        write_s = time.perf_counter() - t
        size = _du(Path(art.path))
        rows.append((o.stage, o.plugin, o.seconds, write_s, read_s, size))
    shutil.rmtree(out / "scratch", ignore_errors=True)

    cmd = [sys.executable, "-m", "vggtface", "run", str(capture), "-w", str(out / "workspace")]
    for stage, entry in cfg.items():
        cmd += ["--set", f"{stage}={entry['plugin']}"]
        cmd += [x for k, v in entry.items() if k not in ("plugin", "input") for x in ("--set", f"{stage}.{k}={v}")]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, VGGTFACE_QUIET="1"))
    cached_s = time.perf_counter() - t
    all_cached = proc.returncode == 0 and proc.stdout.count("cached") == len(ORDER)

    half = ["tracks", "fusion", "solve", "mesh"]
    runs: dict[str, list[float]] = {st: [o.seconds] for o in outcomes for st in half if o.stage == st}
    for _ in range(max(args.repeat - 1, 0)):
        for o in pipe.run(half, force=set(half)):
            if o.stage in runs:
                runs[o.stage].append(o.seconds)
    import statistics

    errs = errors_mm(ws, capture)
    print(f"synthetic capture ({args.template}, {args.views} views): {synth_s:.2f} s")
    print(f"{'stage':<10}{'plugin':<16}{'run s':>8}{'write s':>9}{'read s':>8}{'size MB':>9}")
    for stage, plugin, run_s, write_s, read_s, size in rows:
        print(f"{stage:<10}{plugin:<16}{run_s:>8.3f}{write_s:>9.3f}{read_s:>8.3f}{size / 1e6:>9.2f}")
    med = {st: statistics.median(v) for st, v in runs.items()}
    print(f"geometry half, median of {len(runs['solve'])} runs: " + " + ".join(f"{st} {med[st]:.3f}" for st in half) + f" = {sum(med.values()):.3f} s")
    print(f"fully cached re-run (new process, CLI): {cached_s:.2f} s, all stages cached: {all_cached}")
    print(f"workspace size on disk: {_du(out / 'workspace') / 1e6:.1f} MB")
    for key, value in errs.items():
        print(f"{key:<24}{value:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
