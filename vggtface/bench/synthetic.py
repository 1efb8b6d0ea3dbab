"""`vggtface bench synthetic`: every solver on identical inputs from synthetic captures.

Cases: the FLAME face template (subdivided once) rendered as synthetic captures
(vggtface.synth), levels none/low/typical/hard at 16 views, typical at 8 views, and typical
with strong UV outliers around the eyes (30 % of the eye-region tracks moved 10-40 px, as a
UV network that confuses the eyes would), and typical with a 2 cm cheek patch that only one
view sees (a hand or hair in the others; the patch fused again from that view). The upstream
stages (template, frames, geometry and uv oracles, tracks, fusion) run once per case through
the pipeline (cached in ``--workdir``); then each solver runs on the same SolveProblem.
Evaluation against the capture's ground truth (similarity-aligned on the vertices, mouth
interior removed as the mesh stage does): per-vertex error mean, chamfer mean/median/std in mm
(vggtface.evaluation), the error of the vertices seen by fewer than two views and of the
others and of their 1-ring neighbours, the same for the vertices with fewer than two tracks
within the reference's gate, reprojection RMSE px, seconds.
``--quick``: a small offline smoke subset on self-made problems (no template needed).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

SOLVERS = ("none", "ceres-ba", "ceres-topba", "joint-lm", "alternating")

# name -> (level, views, modification of the problem: None, "eyes" or "occluded")
CASES = {
    "none-16": ("none", 16, None),
    "low-16": ("low", 16, None),
    "typical-16": ("typical", 16, None),
    "hard-16": ("hard", 16, None),
    "typical-8": ("typical", 8, None),
    "typical-16-eyes": ("typical", 16, "eyes"),
    "typical-16-occluded": ("typical", 16, "occluded"),
}

# ablation / default-choosing variants: name -> (solver, params); defaults of ceres-topba:
# template-delta, uniform weights, lam 1, loss none, shared intrinsics, 1 round, adaptive gate 2
VARIANTS: dict[str, tuple[str, dict]] = {
    "topba-paper": ("topba-paper", {}),
    "topba-uniform": ("ceres-topba", {"laplacian": "uniform"}),
    "topba-cot": ("ceres-topba", {"weights": "cotangent"}),
    "topba-lam0.1": ("ceres-topba", {"lam": 0.1}),
    "topba-lam0.3": ("ceres-topba", {"lam": 0.3}),
    "topba-lam3": ("ceres-topba", {"lam": 3.0}),
    "topba-perview": ("ceres-topba", {"shared_intrinsics": False}),
    "topba-perview-prior": ("ceres-topba", {"shared_intrinsics": False, "focal_prior": 0.05}),
    "topba-huber": ("ceres-topba", {"loss": "huber", "loss_scale": 2.0}),
    "topba-2rounds": ("ceres-topba", {"rounds": 2}),
    "topba-gate8": ("ceres-topba", {"adaptive_gate": 0.0}),
    "ba-shared": ("ceres-ba", {"shared_intrinsics": True}),
    "ba-2rounds": ("ceres-ba", {"rounds": 2, "regate": 3.0}),
    "lm-2rounds": ("joint-lm", {"rounds": 2}),
}


def _solver(name: str) -> tuple[Callable, type]:
    if name == "none":
        from vggtface.plugin import Params

        from vggtface.plugins.solve.none import no_solve

        return (lambda problem, params: no_solve(problem)), Params
    if name == "ceres-ba":
        from vggtface.plugins.solve.ceres_ba import CeresBAParams, ceres_ba

        return ceres_ba, CeresBAParams
    if name == "ceres-topba":
        from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba

        return ceres_topba, CeresTopBAParams
    if name == "topba-paper":
        from vggtface.plugins.solve.ceres_topba import PaperTopBAParams, ceres_topba

        return ceres_topba, PaperTopBAParams
    if name == "joint-lm":
        from vggtface.plugins.solve.joint_lm import JointLMParams, joint_lm

        return joint_lm, JointLMParams
    if name == "alternating":
        from vggtface.plugins.solve.alternating import AlternatingParams, alternating

        return alternating, AlternatingParams
    raise SystemExit(f"unknown solver {name!r}; choose from {', '.join(SOLVERS)} or a variant: {', '.join(VARIANTS)}")


# ------------------------------------------------------------------------------- evaluation
def evaluate_points(points: np.ndarray, gt: np.ndarray, faces: np.ndarray, keep: np.ndarray, groups: dict[str, np.ndarray], samples: int) -> dict[str, float]:
    """Per-vertex and chamfer errors (mm) of solved points against ground truth vertices (m);
    for each named vertex group (bool [N]), its size and the mean per-vertex error inside
    (``<name>_per_vertex_mm``) and outside (``<name>_rest_per_vertex_mm``)."""
    from vggtface.evaluation import chamfer_mm, similarity_transform

    from vggtface.geometry import apply_similarity

    sim = similarity_transform(points[keep], gt[keep])
    aligned = apply_similarity(points, *sim)
    err = np.linalg.norm(aligned - gt, axis=1) * 1000.0
    fk = faces[keep[faces].all(1)]
    ch = chamfer_mm(aligned, fk, gt, fk, samples=samples, seed=0)
    out = {
        "per_vertex_mm": float(err[keep].mean()),
        "chamfer_mean_mm": float(ch["mean"]),
        "chamfer_median_mm": float(ch["median"]),
        "chamfer_std_mm": float(ch["std"]),
    }
    for name, mask in groups.items():
        inside, outside = mask & keep, ~mask & keep
        out[f"{name}_vertices"] = int(inside.sum())
        out[f"{name}_per_vertex_mm"] = float(err[inside].mean()) if inside.any() else float("nan")
        out[f"{name}_rest_per_vertex_mm"] = float(err[outside].mean()) if outside.any() else float("nan")
    return out


def sparse_groups(problem, keep: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The bench's weakly-seen vertex groups: ``unseen2`` = seen by fewer than two views (the
    issue's definition); ``gated2`` = fewer than two tracks within the reference's 8 px gate of
    the start (seen, but the data that survives is thin: mostly lips and eyes); and for each,
    ``<group>_ring`` = the other vertices of its 1-ring (what the Laplacian fills it from).
    ``keep`` (bool [N]): the evaluated vertices; groups and rings are restricted to them."""
    from vggtface.plugins.solve.laplacian import adjacency
    from vggtface.plugins.solve.problem import reject_tracks

    gate, _ = reject_tracks(problem, problem.points, problem.intrinsic, problem.extrinsic, 8.0, 256)
    keep = np.ones(problem.num_points, bool) if keep is None else np.asarray(keep, bool)
    groups = {"unseen2": (problem.visible.sum(0) < 2) & keep, "gated2": (gate.sum(0) < 2) & keep}
    adj = adjacency(problem.faces, problem.num_points)
    for name in list(groups):
        mask = groups[name]
        groups[f"{name}_ring"] = (adj @ mask.astype(np.float64) > 0) & ~mask & keep
    return groups


# ------------------------------------------------------------------------------- cases
def _template(path: str | None, workdir: Path) -> dict[str, np.ndarray]:
    from vggtface.pipeline import Pipeline

    cfg: dict[str, Any] = {"plugin": "flame-face"}
    if path:
        cfg["path"] = path
    pipe = Pipeline(str(workdir / "template_ws"), {"template": cfg})
    pipe.run(["template"])
    art = pipe.workspace.current("template")
    out = {name: art[name] for name in art.names()}
    return out, cfg


def _eye_outliers(problem, regions: dict[str, np.ndarray], seed: int = 0):
    """30 % of the visible tracks of the eye-region vertices moved by 10-40 px."""
    rng = np.random.default_rng(seed + 99)
    eyes = np.zeros(problem.num_points, bool)
    for name, idx in regions.items():
        if "eye" in name:
            eyes[idx] = True
    hit = problem.visible & eyes[None, :] & (rng.random(problem.visible.shape) < 0.3)
    d = rng.normal(size=problem.tracks.shape)
    d *= rng.uniform(10, 40, problem.visible.shape + (1,)) / np.linalg.norm(d, axis=-1, keepdims=True)
    tracks = np.where(hit[..., None], problem.tracks + d, problem.tracks)
    return problem.with_(tracks=tracks), int(hit.sum())


def _occlusion(problem, candidates: np.ndarray, regions: dict[str, np.ndarray]):
    """A cheek patch (radius 0.3 x the eye distance, about 2 cm, on the template) that only one
    view sees, as a hand or hair hides it in the others: its tracks are removed from every view
    but the one that sees most of the patch, and the patch is fused again from what is left
    (min-reprojection; a vertex then seen by no view is filled from the aligned template)."""
    from vggtface.geometry import fill_from_template

    from vggtface.plugins.fusion.fusion import min_reprojection_fusion

    tv = problem.template
    eye_r, eye_l, mouth = (tv[regions[k]].mean(0) for k in ("right_eye", "left_eye", "mouth"))
    eyes = 0.5 * (eye_r + eye_l)
    cheek = mouth + 1.3 * (eye_r - eyes) + 0.35 * (eyes - mouth)
    centre = int(np.argmin(np.linalg.norm(tv - cheek, axis=1)))
    patch = np.linalg.norm(tv - tv[centre], axis=1) < 0.3 * np.linalg.norm(eye_r - eye_l)
    keep_view = int(np.argmax(problem.visible[:, patch].sum(1)))
    visible = problem.visible.copy()
    visible[:, patch] = False
    visible[keep_view, patch] = problem.visible[keep_view, patch]
    fused, seen = min_reprojection_fusion(candidates, visible, problem.tracks, problem.intrinsic, problem.extrinsic)
    points = problem.points.copy()
    points[patch] = fused[patch]
    seen_all = problem.seen.copy()
    seen_all[patch] = seen[patch]
    points = fill_from_template(points, seen_all, tv)
    return problem.with_(visible=visible, points=points, seen=seen_all), int(patch.sum())


def build_case(name: str, workdir: Path, template_path: str | None, seed: int = 0, fusion: str = "mean"):
    """(SolveProblem, ground truth [N,3], faces, keep mask, upstream seconds, info) of a case."""
    from vggtface.pipeline import Pipeline
    from vggtface.synth.capture import load_capture, make_capture, write_capture

    from vggtface.plugins.solve.problem import from_inputs

    level, views, change = CASES[name]
    tpl, tpl_cfg = _template(template_path, workdir)
    regions = {k.split("/", 1)[1]: v for k, v in tpl.items() if k.startswith("regions/")}
    cap_dir = workdir / f"capture-{level}-{views}-{seed}"
    if not (cap_dir / "synthetic.npz").is_file():
        cap = make_capture(tpl["vertices"], tpl["faces"], tpl["uvs"], views=views, level=level, seed=seed, regions=regions)
        write_capture(cap, cap_dir)
    cap = load_capture(cap_dir, images=False)
    cfg = {
        "template": tpl_cfg,
        "frames": {"plugin": "auto", "input": str(cap_dir)},
        "geometry": {"plugin": "oracle", "level": level, "seed": seed},
        "uv": {"plugin": "oracle", "level": level, "seed": seed},
        "fusion": {"plugin": fusion},
    }
    pipe = Pipeline(str(workdir / f"ws-{level}-{views}-{seed}"), cfg)
    outcomes = pipe.run(["fusion"])
    inputs = {s: pipe.workspace.current(s) for s in ("tracks", "fusion", "geometry", "template")}
    problem = from_inputs(inputs)
    info: dict[str, Any] = {"upstream": {o.stage: round(o.seconds, 3) for o in outcomes}}
    if change == "eyes":
        problem, n_bad = _eye_outliers(problem, regions, seed)
        info["eye_outlier_tracks"] = n_bad
    elif change == "occluded":
        problem, n_patch = _occlusion(problem, np.asarray(inputs["tracks"]["points"], dtype=np.float64), regions)
        info["occluded_vertices"] = n_patch
    keep = np.ones(problem.num_points, bool)
    for rname in ("mouth_interior",):
        if rname in regions:
            keep[regions[rname]] = False
    return problem, np.asarray(cap.vertices_gt, dtype=np.float64), np.asarray(tpl["faces"]), keep, info


def quick_cases():
    """Self-made problems (no template, no pipeline): for --quick."""
    from .problems import make_case

    out = {}
    for name, kw in {"quick-exact": dict(noise_px=0.0), "quick-noisy": dict(noise_px=0.7, outlier_fraction=0.03)}.items():
        case = make_case(views=12, rows=40, cols=34, seed=3, **kw)
        keep = np.ones(case.problem.num_points, bool)
        out[name] = (case.problem, case.true_points, case.problem.faces, keep, {})
    return out


# ------------------------------------------------------------------------------- running
def run_solver(label: str, problem, gt, faces, keep, samples: int, overrides: dict) -> dict[str, Any]:
    solver, params = VARIANTS.get(label, (label, {}))
    fn, pcls = _solver(solver)
    kw = {**params, **overrides.get(solver, {})}
    p = pcls(**{k: v for k, v in kw.items() if k in pcls.model_fields})
    t0, c0 = time.perf_counter(), time.process_time()
    sol = fn(problem, p)
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    row = {"solver": label, "seconds": round(seconds, 3), "cpu_seconds": round(cpu, 3), "rmse_px": sol.report["rmse_px"]["after"]}
    row.update(evaluate_points(sol.points, gt, faces, keep, sparse_groups(problem, keep), samples))
    row["iterations"] = sol.report["iterations"]
    row["final_cost"] = sol.report["costs"]["total"]["final"]
    return row


def format_table(rows: list[dict[str, Any]]) -> str:
    cols = [
        ("case", "{}"),
        ("solver", "{}"),
        ("per_vertex_mm", "{:.3f}"),
        ("chamfer_mean_mm", "{:.3f}"),
        ("chamfer_median_mm", "{:.3f}"),
        ("chamfer_std_mm", "{:.3f}"),
        ("unseen2_vertices", "{}"),
        ("unseen2_per_vertex_mm", "{:.3f}"),
        ("unseen2_ring_per_vertex_mm", "{:.3f}"),
        ("unseen2_rest_per_vertex_mm", "{:.3f}"),
        ("gated2_vertices", "{}"),
        ("gated2_per_vertex_mm", "{:.3f}"),
        ("gated2_ring_per_vertex_mm", "{:.3f}"),
        ("gated2_rest_per_vertex_mm", "{:.3f}"),
        ("rmse_px", "{:.3f}"),
        ("seconds", "{:.2f}"),
        ("cpu_seconds", "{:.2f}"),
    ]
    head = ["case", "solver", "per-vertex", "chamfer mean", "median", "std", "n <2 views", "<2 views", "1-ring", ">=2 views", "n <2 inl.", "<2 inl.", "1-ring", ">=2 inl.", "RMSE px", "s", "cpu s"]
    cells = [head]
    for r in rows:
        cells.append([(fmt.format(r[k]) if r.get(k) is not None and not (isinstance(r[k], float) and np.isnan(r[k])) else "-") for k, fmt in cols])
    widths = [max(len(c[i]) for c in cells) for i in range(len(head))]
    lines = ["| " + " | ".join(c[i].ljust(widths[i]) for i in range(len(head))) + " |" for c in cells]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table (mm, px, s); ``--json OUT`` writes the rows."""
    ap = argparse.ArgumentParser(prog="vggtface bench synthetic", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", nargs="*", default=None, help=f"cases (default all): {', '.join(CASES)}")
    ap.add_argument("--solvers", nargs="*", default=None, help=f"solvers or variants (default: {', '.join(SOLVERS)}); variants: {', '.join(VARIANTS)}")
    ap.add_argument("--variants", action="store_true", help="also run the ablation/default-choosing variants")
    ap.add_argument("--quick", action="store_true", help="small offline smoke subset on self-made problems")
    ap.add_argument("--json", dest="json_out", default=None, help="write the rows as JSON to this file")
    ap.add_argument("--workdir", default=None, help="where captures and workspaces are cached (default: a temporary folder)")
    ap.add_argument("--template", default=None, help="FLAME template path (PLY or its folder; default: the flame-face plugin's resolution)")
    ap.add_argument("--samples", type=int, default=20000, help="chamfer samples per surface")
    ap.add_argument("--seed", type=int, default=0, help="capture and noise seed")
    from vggtface.stages import DEFAULT_PLUGINS

    ap.add_argument("--fusion", default=DEFAULT_PLUGINS["fusion"], help="fusion plugin of the upstream (mean or min-reprojection; default: the pipeline's)")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="solver param override, e.g. ceres-topba.lam=0.3")
    args = ap.parse_args(argv)

    overrides: dict[str, dict] = {}
    for item in args.sets:
        key, _, val = item.partition("=")
        solver, _, param = key.partition(".")
        try:
            value: Any = json.loads(val)
        except json.JSONDecodeError:
            value = val
        overrides.setdefault(solver, {})[param] = value
    solvers = list(args.solvers or SOLVERS)
    if args.variants:
        solvers += [v for v in VARIANTS if v not in solvers]
    if args.quick:
        solvers = list(args.solvers or ("none", "ceres-ba", "ceres-topba", "joint-lm"))
        cases = quick_cases()
    else:
        import tempfile

        workdir = Path(args.workdir or tempfile.mkdtemp(prefix="vggtface-bench-"))
        workdir.mkdir(parents=True, exist_ok=True)
        names = args.cases or list(CASES)
        bad = [c for c in names if c not in CASES]
        if bad:
            print(f"unknown case(s) {', '.join(bad)}; choose from {', '.join(CASES)}", file=sys.stderr)
            return 2
        cases = {}
        for name in names:
            print(f"[bench] preparing {name} in {workdir}", file=sys.stderr, flush=True)
            cases[name] = build_case(name, workdir, args.template or os.environ.get("VGGTFACE_TEMPLATE"), args.seed, args.fusion)
    rows = []
    for name, (problem, gt, faces, keep, info) in cases.items():
        for label in solvers:
            print(f"[bench] {name}: {label}", file=sys.stderr, flush=True)
            row = {"case": name, **run_solver(label, problem, gt, faces, keep, args.samples, overrides)}
            if not args.quick:
                row["fusion"] = args.fusion
            row.update({k: v for k, v in info.items() if k != "upstream"})
            rows.append(row)
    print(format_table(rows))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(rows, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
