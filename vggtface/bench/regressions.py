"""`vggtface bench regressions`: the checks a change of the default solve must pass, in one run.

1. **Time**: the default solve (``DEFAULT_PLUGINS["solve"]`` with its defaults) at 16 views
   (``blobs`` typical-16: FLAME, official layout, 518 px) against a baseline on the same
   problem, in alternating subprocesses (``--rounds`` x ``--repeat`` solves each, after one
   warm-up solve that pays the imports), so both see the machine at the same moments. The
   baseline is the code of a git revision of this checkout (``--baseline-rev``, exported with
   ``git archive`` into the work folder and imported from there) or this code with
   ``--baseline-set SOLVER.PARAM=VALUE`` overrides (``--baseline-rev none``). Printed: median
   wall and CPU seconds of each and their ratio (target: at most ``--time-budget``).
2. **Fusion**: the default solver started from ``fusion=mean`` (the paper's, the default)
   against it started from ``fusion=min-reprojection`` (the official code's start), per family:
   mean and worst per-case chamfer ratio (target: the family mean at most 1.05, whichever
   fusion is the default).
3. **topba-paper**: on every case: guard warnings, degeneracy, the ratio to ``alternating``
   (target: no warning, at most 1.10x).
4. **Level none**: the default solve's per-vertex error on ``classic`` none-16 (target: at most
   0.3 mm).
Each check prints its table with a verdict; the last line names the checks that failed (exit 1).
The cases are the benchmark's (``vggtface bench synthetic``), cached in ``--workdir``; like it, checks
2-3 leave out the held-out family (``synthetic.HELD_OUT``) unless ``--family`` names it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tarfile
from pathlib import Path
from typing import Any

import numpy as np

from vggtface.stages import DEFAULT_PLUGINS

from .synthetic import (
    CASES,
    CHOICE_FAMILIES,
    FAMILIES,
    FAMILY_CASES,
    HELD_OUT,
    REFERENCE_FUSION,
    REFERENCE_TRACKS,
    build_case,
    build_family_case,
    run_solver,
)

BASELINE_REV = "0027015"
"""The revision whose default solve the time budget is measured against (main before issue 25)."""

TIME_CASE = ("blobs", "typical-16")
NONE_CASE = ("classic", "none-16")

_RUNNER = r"""
import dataclasses, importlib.util, json, sys, time
root, problem_path, repeat, sets = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
if root:
    sys.path.insert(0, root)
    import vggtface
    assert vggtface.__file__.startswith(root), vggtface.__file__
    for name, sub in (("vggtface.stages", "stages"), ("vggtface.plugins", "plugins")):
        spec = importlib.util.spec_from_file_location(
            name, f"{root}/{sub}/__init__.py", submodule_search_locations=[f"{root}/{sub}"]
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
import numpy as np
from vggtface.bench.synthetic import _solver
from vggtface.plugins.solve.problem import SolveProblem
from vggtface.stages import DEFAULT_PLUGINS
fields = {f.name for f in dataclasses.fields(SolveProblem)}
with np.load(problem_path) as z:
    kw = {k: z[k] for k in z.files if k in fields}
kw["image_size"] = tuple(int(x) for x in kw["image_size"])
if "start_is_min_reprojection" in kw:
    kw["start_is_min_reprojection"] = bool(kw["start_is_min_reprojection"])
problem = SolveProblem(**kw)
name = DEFAULT_PLUGINS["solve"]
found = _solver(name)  # (function, Params) before the solvers were plugins with solve(problem, params)
fn, pcls = found if isinstance(found, tuple) else (found.solve, found.Params)
params = pcls(**sets.get(name, {}))
fn(problem, params)
runs = []
for _ in range(repeat):
    t0, c0 = time.perf_counter(), time.process_time()
    sol = fn(problem, params)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    runs.append({"wall": wall, "cpu": cpu, "iterations": sol.report.get("iterations")})
print(json.dumps({"solver": name, "runs": runs, "warnings": list(sol.report.get("warnings", []))}))
"""


def save_problem(problem, path: Path) -> Path:
    """The SolveProblem's array and scalar fields as an npz (None fields left out)."""
    arrays = {}
    for f in dataclasses.fields(problem):
        value = getattr(problem, f.name)
        if value is not None:
            arrays[f.name] = np.asarray(value)
    np.savez(path, **arrays)
    return path


def export_revision(rev: str, workdir: Path) -> Path:
    """The tree of git revision ``rev`` of this checkout, exported once into ``workdir``."""
    repo = Path(__file__).resolve().parents[2]
    sha = subprocess.run(
        ["git", "-C", str(repo), "rev-parse", "--verify", f"{rev}^{{commit}}"], capture_output=True, text=True
    )
    if sha.returncode != 0:
        raise SystemExit(
            f"--baseline-rev {rev}: not a revision of the git checkout at {repo} ({sha.stderr.strip()}); "
            "give another revision, or --baseline-rev none with --baseline-set SOLVER.PARAM=VALUE."
        )
    out = workdir / f"baseline-{sha.stdout.strip()[:12]}"
    if not (out / "vggtface" / "__init__.py").is_file():
        out.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(
            ["git", "-C", str(repo), "archive", "--format=tar", sha.stdout.strip()], capture_output=True, check=True
        )
        tar_path = workdir / "baseline.tar"
        tar_path.write_bytes(archive.stdout)
        with tarfile.open(tar_path) as tar:
            tar.extractall(out, filter="data")
        tar_path.unlink()
    return out


def _run_timer(root: str, problem_path: Path, repeat: int, sets: dict) -> dict[str, Any]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run(
        [sys.executable, "-c", _RUNNER, root, str(problem_path), str(repeat), json.dumps(sets)],
        capture_output=True,
        text=True,
        env=env,
    )
    if proc.returncode != 0:
        raise RuntimeError(
            f"the solve timer failed ({'baseline ' + root if root else 'this code'}):\n{proc.stderr[-2000:]}"
        )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def time_check(
    problem, workdir: Path, rev: str | None, baseline_sets: dict, rounds: int, repeat: int
) -> dict[str, Any]:
    """Median solve seconds of this code's default and of the baseline, interleaved (see the module doc)."""
    path = save_problem(problem, workdir / "time-problem.npz")
    root = str(export_revision(rev, workdir)) if rev else ""
    runs: dict[str, list[dict]] = {"default": [], "baseline": []}
    warnings: dict[str, list[str]] = {}
    for _ in range(rounds):
        for label, args in (("baseline", (root, baseline_sets)), ("default", ("", {}))):
            out = _run_timer(args[0], path, repeat, args[1])
            runs[label] += out["runs"]
            warnings[label] = out["warnings"]
    med = {label: {k: statistics.median(r[k] for r in rs) for k in ("wall", "cpu")} for label, rs in runs.items()}
    return {
        "baseline": rev or "this code with --baseline-set",
        "baseline_sets": baseline_sets,
        "seconds": med,
        "ratio_wall": med["default"]["wall"] / med["baseline"]["wall"],
        "ratio_cpu": med["default"]["cpu"] / med["baseline"]["cpu"],
        "iterations": {label: [r["iterations"] for r in rs] for label, rs in runs.items()},
        "warnings": warnings,
    }


def _parse_sets(items: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items:
        key, _, val = item.partition("=")
        solver, _, param = key.partition(".")
        try:
            value: Any = json.loads(val)
        except json.JSONDecodeError:
            value = val
        out.setdefault(solver, {})[param] = value
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the checks (module doc) and print one table each; ``--json OUT`` writes the figures."""
    ap = argparse.ArgumentParser(prog="vggtface bench regressions", description=__doc__.split("\n\n")[0])
    ap.add_argument("--template", default=None, help="FLAME template path (PLY or its folder)")
    ap.add_argument("--workdir", required=True, help="where captures, workspaces and the baseline's code are cached")
    ap.add_argument(
        "--family",
        dest="families",
        action="append",
        default=None,
        choices=FAMILIES,
        help=f"families of checks 2-3 (default: all but the held-out {HELD_OUT}, which runs only when named)",
    )
    ap.add_argument(
        "--checks", nargs="*", default=["time", "fusion", "paper", "none"], choices=["time", "fusion", "paper", "none"]
    )
    ap.add_argument(
        "--baseline-rev",
        default=BASELINE_REV,
        help=f"git revision of the time baseline (default {BASELINE_REV}); 'none': this code with --baseline-set",
    )
    ap.add_argument(
        "--baseline-set",
        dest="baseline_sets",
        action="append",
        default=[],
        help="SOLVER.PARAM=VALUE of the baseline's default solver",
    )
    ap.add_argument("--rounds", type=int, default=3, help="alternations of baseline and default in the time check")
    ap.add_argument("--repeat", type=int, default=3, help="solves per subprocess in the time check")
    ap.add_argument(
        "--time-budget", type=float, default=1.2, help="allowed ratio of the default's solve time to the baseline's"
    )
    ap.add_argument("--samples", type=int, default=20000, help="chamfer samples per surface")
    ap.add_argument("--json", dest="json_out", default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)
    workdir = Path(args.workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    template = args.template or os.environ.get("VGGTFACE_TEMPLATE")
    default = DEFAULT_PLUGINS["solve"]
    rev = None if str(args.baseline_rev).lower() == "none" else args.baseline_rev
    families = list(args.families or CHOICE_FAMILIES)
    result: dict[str, Any] = {"default_solver": default}
    failed: list[str] = []

    def case(fam: str, name: str, fusion: str = DEFAULT_PLUGINS["fusion"], tracks: dict | None = None):
        if fam == "classic":
            return build_case(name, workdir, template, 0, fusion, tracks)
        return build_family_case(fam, name, workdir, template, 0, fusion, tracks)

    def names(fam: str) -> list[str]:
        return list(CASES if fam == "classic" else FAMILY_CASES[fam])

    if "time" in args.checks:
        print(f"[regressions] time: {'/'.join(TIME_CASE)}", file=sys.stderr, flush=True)
        t = time_check(case(*TIME_CASE)[0], workdir, rev, _parse_sets(args.baseline_sets), args.rounds, args.repeat)
        result["time"] = t
        passed = t["ratio_cpu"] <= args.time_budget
        if not passed:
            failed.append("time")
        print(f"| solve at 16 views ({'/'.join(TIME_CASE)}) | median wall s | median CPU s |\n|---|---|---|")
        for label in ("baseline", "default"):
            name = f"baseline ({t['baseline']})" if label == "baseline" else f"default ({default})"
            print(f"| {name} | {t['seconds'][label]['wall']:.3f} | {t['seconds'][label]['cpu']:.3f} |")
        verdict = "ok" if passed else "OVER"
        ratios = f"{t['ratio_wall']:.3f} | {t['ratio_cpu']:.3f} {verdict}"
        print(f"| ratio (target at most {args.time_budget:.2f}) | {ratios} |\n")
    if "fusion" in args.checks:
        lines = [
            "| family | cases | from fusion=mean / from min-reprojection, mean | worst case | mean at most 1.05 |",
            "|---|---|---|---|---|",
        ]
        result["fusion"] = {}
        for fam in families:
            ratios = []
            for name in names(fam):
                print(f"[regressions] fusion: {fam}/{name}", file=sys.stderr, flush=True)
                built = [case(fam, name, fusion) for fusion in ("mean", "min-reprojection")]
                gt, faces, keep = built[0][1:4]
                rows = [run_solver(default, b[0], gt, faces, keep, args.samples, {}) for b in built]
                ratios.append(rows[0]["chamfer_mean_mm"] / rows[1]["chamfer_mean_mm"])
            worst = max(ratios)
            passed = float(np.mean(ratios)) <= 1.05
            if not passed:
                failed.append("fusion")
            result["fusion"][fam] = {"ratios": ratios, "mean": float(np.mean(ratios)), "worst": worst}
            lines.append(
                f"| {fam} | {len(ratios)} | {np.mean(ratios):.3f} | {worst:.3f} | {'ok' if passed else 'NO'} |"
            )
        print("\n".join(lines) + "\n")
    if "paper" in args.checks:
        lines = [
            "| family | cases | topba-paper / alternating, mean | worst case | guard warnings | degenerate "
            "| no warning, worst at most 1.10 |",
            "|---|---|---|---|---|---|---|",
        ]
        result["paper"] = {}
        for fam in families:
            ratios, warned, degenerate = [], 0, 0
            for name in names(fam):
                print(f"[regressions] topba-paper: {fam}/{name}", file=sys.stderr, flush=True)
                problem, gt, faces, keep, _ = case(fam, name)
                paper = run_solver("topba-paper", problem, gt, faces, keep, args.samples, {})
                ref = run_solver(
                    "alternating",
                    case(fam, name, REFERENCE_FUSION, REFERENCE_TRACKS)[0],
                    gt,
                    faces,
                    keep,
                    args.samples,
                    {},
                )
                ratios.append(paper["chamfer_mean_mm"] / ref["chamfer_mean_mm"])
                warned += bool(paper["warnings"])
                degenerate += bool((paper.get("guard") or {}).get("fallback_problems"))
            passed = max(ratios) <= 1.10 and not warned
            if not passed:
                failed.append("paper")
            result["paper"][fam] = {"ratios": ratios, "warned": warned, "degenerate": degenerate, "passed": passed}
            lines.append(
                f"| {fam} | {len(ratios)} | {np.mean(ratios):.3f} | {max(ratios):.3f} | {warned} | {degenerate} "
                f"| {'ok' if passed else 'NO'} |"
            )
        print("\n".join(lines) + "\n")
    if "none" in args.checks:
        print(f"[regressions] level none: {'/'.join(NONE_CASE)}", file=sys.stderr, flush=True)
        problem, gt, faces, keep, _ = case(*NONE_CASE)
        row = run_solver(default, problem, gt, faces, keep, args.samples, {})
        passed = row["per_vertex_mm"] <= 0.3
        if not passed:
            failed.append("none")
        result["none"] = {"per_vertex_mm": row["per_vertex_mm"], "chamfer_mean_mm": row["chamfer_mean_mm"]}
        verdict = "ok" if passed else "OVER"
        print(f"| level none ({'/'.join(NONE_CASE)}) | per-vertex mm | chamfer mm |\n|---|---|---|")
        figures = f"{row['per_vertex_mm']:.3f} {verdict} | {row['chamfer_mean_mm']:.3f}"
        print(f"| {default} (target per-vertex at most 0.3) | {figures} |\n")
    failed = list(dict.fromkeys(failed))  # each check once, in the order run
    result["failed"] = failed
    print("all checks passed" if not failed else f"all checks did NOT pass (failed: {', '.join(failed)})")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result, indent=1, default=float) + "\n")
    return 1 if failed else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
