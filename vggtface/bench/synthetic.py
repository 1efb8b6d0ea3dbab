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
``alternating`` (the reference scheme, the official code's) runs on the official tracks
(:data:`REFERENCE_TRACKS`) from the official start (:data:`REFERENCE_FUSION`), the other solvers on
the pipeline's default (or ``--set tracks.*``, ``--fusion``).
``--quick``: a small offline smoke subset on self-made problems (no template needed).
"""

from __future__ import annotations

import argparse
import json
import shutil
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from vggtface.evaluation import chamfer_mm, flipped_faces, folded_faces, similarity_transform
from vggtface.geometry import apply_similarity, fill_from_template
from vggtface.min_reprojection import min_reprojection_fusion
from vggtface.errors import UserError
from vggtface.pipeline import Pipeline
from vggtface.plugin import Plugin
from vggtface.plugins.mesh.quality import FOLD_WARNING, quality_report, quality_warnings
from vggtface.plugins.solve.laplacian import adjacency
from vggtface.plugins.solve.problem import SolveProblem, from_inputs, reject_tracks
from vggtface.registry import load, names
from vggtface.stages import DEFAULT_PLUGINS, STAGES
from vggtface.synth.capture import load_capture, make_capture, write_capture
from vggtface.synth.drift import DRIFT_LEVELS, write_drift_layout
from vggtface.synth.families import FAMILIES as LAYOUT_LEVELS
from vggtface.synth.families import write_layout
from vggtface.synth.fringe import fringe
from vggtface.synth.phone import GENERATOR as PHONE_GENERATOR
from vggtface.synth.phone import PHONE_LEVELS, phone_cameras, phone_detail, write_phone_layout
from vggtface.synth.problems import make_case
from vggtface.synth.rig import GENERATOR as RIG_GENERATOR
from vggtface.synth.rig import RIG_LEVELS, rig_cameras, rig_detail, write_rig_layout
from vggtface.synth.selfie import GENERATOR as SELFIE_GENERATOR
from vggtface.synth.selfie import SELFIE_LEVELS, selfie_cameras, selfie_detail, write_selfie_layout

SOLVERS = ("none", "ceres-ba", "ceres-topba", "joint-lm", "alternating")
REFERENCE = "alternating"
REFERENCE_TRACKS = {"fit": "idw", "percentile": 70.0, "max_distance_factor": 0.0, "candidate_k": 0}
"""The reference scheme stands for the official code, so it always runs on the official
tracks (the K nearest pixels' inverse-distance blend for the track and the candidate, visible below
each view's 70th percentile of UV distances, no absolute gate), whatever the upstream of the others."""
REFERENCE_FUSION = "min-reprojection"
"""... and from the official code's start (each vertex's best-reprojecting per-view candidate),
whatever the ``--fusion`` of the others."""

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
# template-delta, uniform weights, lam 1.5, Cauchy loss (2 px), a focal per view held, 1 round,
# adaptive gate 2, then the refinement (surface 0.4 adaptive, 2 steps, unfold) (plugins/solve/params.py)
VARIANTS: dict[str, tuple[str, dict]] = {
    "topba-paper": ("topba-paper", {}),
    "topba-uniform": ("ceres-topba", {"laplacian": "uniform"}),
    "topba-cot": ("ceres-topba", {"weights": "cotangent"}),
    "topba-lam1": ("ceres-topba", {"lam": 1.0}),
    "topba-lam3": ("ceres-topba", {"lam": 3.0}),
    "topba-lam5": ("ceres-topba", {"lam": 5.0}),
    "topba-squared": ("ceres-topba", {"loss": "none"}),
    "topba-squared-lam1": ("ceres-topba", {"loss": "none", "lam": 1.0}),
    "topba-huber": ("ceres-topba", {"loss": "huber"}),
    "topba-cauchy3px": ("ceres-topba", {"loss_scale": 3.0}),
    "topba-cauchy1px": ("ceres-topba", {"loss_scale": 1.0}),
    "topba-perview": ("ceres-topba", {"shared_intrinsics": False}),
    "topba-shared": ("ceres-topba", {"shared_intrinsics": True}),
    "topba-perview-prior": ("ceres-topba", {"shared_intrinsics": False, "refine_focal": True, "focal_prior": 0.01}),
    "topba-perview-prior3": ("ceres-topba", {"shared_intrinsics": False, "refine_focal": True, "focal_prior": 0.003}),
    "topba-perview-free": ("ceres-topba", {"shared_intrinsics": False, "refine_focal": True}),
    "topba-focal-held": ("ceres-topba", {"refine_focal": False}),
    "topba-2rounds": ("ceres-topba", {"rounds": 2}),
    "topba-gate8": ("ceres-topba", {"adaptive_gate": 0.0}),
    "topba-gate3": ("ceres-topba", {"adaptive_gate": 3.0}),
    "topba-gate4": ("ceres-topba", {"adaptive_gate": 4.0}),
    "topba-gate20": ("ceres-topba", {"adaptive_gate": 0.0, "max_reproj_error": 20.0}),
    "topba-gate3-2rounds": ("ceres-topba", {"adaptive_gate": 3.0, "rounds": 2}),
    "topba-gate8-lam3": ("ceres-topba", {"adaptive_gate": 0.0, "lam": 3.0}),
    "topba-perview-gate8": ("ceres-topba", {"adaptive_gate": 0.0, "shared_intrinsics": False}),
    "ba-squared": ("ceres-ba", {"loss": "none"}),
    "lm-2rounds": ("joint-lm", {"rounds": 2}),
    # the evidence beyond reprojection and the unfolded triangles (plugins/solve/refine.py)
    "topba-before": ("ceres-topba", {"lam": 2.0, "surface": 0.0, "unfold": False}),
    "topba-surface-lam2": ("ceres-topba", {"lam": 2.0, "unfold": False}),
    "topba-unfold-lam2": ("ceres-topba", {"lam": 2.0}),
    "topba-no-surface": ("ceres-topba", {"surface": 0.0}),
    "topba-surface-fixed0.3": ("ceres-topba", {"surface": 0.3, "surface_adaptive": False}),
    "topba-surface-fixed1": ("ceres-topba", {"surface": 1.0, "surface_adaptive": False}),
    "topba-surface0.6": ("ceres-topba", {"surface": 0.6}),
    "topba-surface-deg2": ("ceres-topba", {"surface_degree": 2}),
    "topba-tangent3": ("ceres-topba", {"tangent_weight": 3.0}),
    "topba-refine3": ("ceres-topba", {"refine_iterations": 3}),
    "topba-surface0.3": ("ceres-topba", {"surface": 0.3}),
    "topba-surface0.5-tangent2": ("ceres-topba", {"surface": 0.5, "tangent_weight": 2.0}),
    "topba-surface-tracked": ("ceres-topba", {"surface_pairs": "tracked"}),
    "topba-no-layout": ("ceres-topba", {"layout": False}),
    "topba-surface-pooled": ("ceres-topba", {"surface_per_view": False}),
}


def _solver(name: str) -> Plugin:
    """The solve plugin ``name`` from the registry: one with ``solve(problem, params)`` (every solve
    plugin of this package, :class:`vggtface.plugins.solve.base.SolverPlugin`)."""
    try:
        plugin = load("solve", name)
    except UserError:
        raise SystemExit(
            f"unknown solver {name!r}; choose from {', '.join(_known())} or a variant: {', '.join(VARIANTS)}"
        ) from None
    if not callable(getattr(plugin, "solve", None)):
        raise SystemExit(
            f"the solve plugin {name!r} has no solve(problem, params) method, so it cannot be benched on a SolveProblem"
        )
    return plugin


def _known() -> list[str]:
    """The installed solve plugins."""
    return names("solve")


# ------------------------------------------------------------------------------- evaluation
def evaluate_points(
    points: np.ndarray,
    gt: np.ndarray,
    faces: np.ndarray,
    keep: np.ndarray,
    groups: dict[str, np.ndarray],
    samples: int,
    template: np.ndarray | None = None,
) -> dict[str, float]:
    """Per-vertex and chamfer errors (mm) of solved points against ground truth vertices (m), and
    the percentage of the evaluated faces flipped against the ground truth's
    (``flipped_percent``), of those that the ground truth itself folds against a neighbour
    (``flipped_truth_folded_percent``), of those that it turns over against the ``template``
    [N,3] similarity-aligned to it (``flipped_truth_turned_percent``; a patch turned over whole
    folds against its neighbours only along its border), and of the rest
    (``flipped_smooth_percent``: flips where the truth does neither); for each named vertex
    group (bool [N]), its size and the mean per-vertex error inside (``<name>_per_vertex_mm``)
    and outside (``<name>_rest_per_vertex_mm``)."""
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
    nan = float("nan")
    out["flipped_percent"] = out["flipped_truth_folded_percent"] = out["flipped_smooth_percent"] = nan
    if template is not None:
        out["flipped_truth_turned_percent"] = nan
    if len(fk):
        flipped = flipped_faces(aligned, gt, fk)
        own = folded_faces(gt, fk)
        out["flipped_percent"] = float(100.0 * flipped.mean())
        out["flipped_truth_folded_percent"] = float(100.0 * (flipped & own).mean())
        if template is not None:
            t = np.asarray(template, dtype=np.float64)
            turned = flipped_faces(apply_similarity(t, *similarity_transform(t[keep], gt[keep])), gt, fk)
            out["flipped_truth_turned_percent"] = float(100.0 * (flipped & turned).mean())
            own |= turned
        out["flipped_smooth_percent"] = float(100.0 * (flipped & ~own).mean())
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


def build_case(
    name: str,
    workdir: Path,
    template_path: str | None,
    seed: int = 0,
    fusion: str = DEFAULT_PLUGINS["fusion"],
    tracks: dict | None = None,
    geometry: dict | None = None,
):
    """(SolveProblem, ground truth [N,3], faces, keep mask, upstream seconds, info) of a case;
    ``tracks``: knn-uv params of the upstream (the bench's ``--set tracks.NAME=VALUE``);
    ``geometry``: the oracle geometry's params besides its level and seed (``--set
    geometry.scene_warp=false``), run in a workspace of their own."""
    level, views, change = CASES[name]
    tpl, tpl_cfg = _template(template_path, workdir)
    regions = {k.split("/", 1)[1]: v for k, v in tpl.items() if k.startswith("regions/")}
    cap_dir = workdir / f"capture-{level}-{views}-{seed}"
    if not (cap_dir / "synthetic.npz").is_file():
        cap = make_capture(
            tpl["vertices"], tpl["faces"], tpl["uvs"], views=views, level=level, seed=seed, regions=regions
        )
        write_capture(cap, cap_dir)
    cap = load_capture(cap_dir, images=False)
    cfg = {
        "template": tpl_cfg,
        "frames": {"plugin": "auto", "input": str(cap_dir)},
        "geometry": {"plugin": "oracle", "level": level, "seed": seed, **(geometry or {})},
        "uv": {"plugin": "oracle", "level": level, "seed": seed},
        "tracks": {"plugin": "knn-uv", **(tracks or {})},
        "fusion": {"plugin": fusion},
    }
    changed = "".join(f"-{k}={v}" for k, v in sorted((geometry or {}).items()))
    pipe = Pipeline(str(workdir / f"ws-{level}-{views}-{seed}{changed}"), cfg)
    outcomes = pipe.run(["fusion"])
    inputs = {s: pipe.workspace.current(s) for s in STAGES["solve"].inputs}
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


# family -> case -> (level, views, shape_scale); the classic family is CASES above
FAMILY_CASES: dict[str, dict[str, tuple[str, int, float]]] = {
    fam: {
        "typical-16": ("typical", 16, 1.0),
        "hard-16": ("hard", 16, 1.0),
        "typical-8": ("typical", 8, 1.0),
        "typical-24-shape2": ("typical", 24, 2.0),
    }
    for fam in ("bend", "blobs")
}
FAMILY_CASES["drift"] = {
    "typical-16": ("typical", 16, 1.0),
    "hard-16": ("hard", 16, 1.0),
    "typical-12": ("typical", 12, 1.0),
    "typical-20-shape1.5": ("typical", 20, 1.5),
}
FAMILY_CASES["selfie"] = {
    "typical-6": ("typical", 6, 1.0),
    "typical-4": ("typical", 4, 1.0),
    "hard-6": ("hard", 6, 1.0),
    "typical-10-shape2": ("typical", 10, 2.0),
}
FAMILY_CASES["rig"] = {
    "typical-6": ("typical", 6, 1.0),
    "typical-4": ("typical", 4, 1.0),
    "hard-9": ("hard", 9, 1.0),
    "typical-14-shape1.5": ("typical", 14, 1.5),
}
FAMILY_CASES["phone"] = {
    "typical-5": ("typical", 5, 1.0),
    "typical-4": ("typical", 4, 1.0),
    "hard-6": ("hard", 6, 1.0),
    "typical-8-shape1.5": ("typical", 8, 1.5),
}
FAMILIES = ("classic", *FAMILY_CASES)
DETAIL_MM = 0.3
"""A vertex the person-specific detail moved farther than this (mm) is in the ``detail`` group."""
HELD_OUT = "phone"
"""The family kept out of every choice of the defaults, to report them: not run unless named
(``--family phone``) and never one of the families ``--variants`` chooses on. (``drift`` was
kept out of the choices before ``selfie`` and ``rig`` were written; ``rig`` until issue 25's
second round, when it joined the choices and ``phone`` was written to be kept out.)"""
CHOICE_FAMILIES = tuple(f for f in FAMILIES if f != HELD_OUT)
"""The families a run covers by default: every family but the held-out one."""

# family -> (capture geometry, person detail, writer, generator version) of the families with their own captures
OWN_CAPTURES = {
    "selfie": (selfie_cameras, selfie_detail, write_selfie_layout, SELFIE_GENERATOR),
    "rig": (rig_cameras, rig_detail, write_rig_layout, RIG_GENERATOR),
    "phone": (phone_cameras, phone_detail, write_phone_layout, PHONE_GENERATOR),
}


def _magnitudes(family: str, level: str) -> dict:
    """The magnitudes of a layout family's level as its capture.json records them."""
    own = {"drift": DRIFT_LEVELS, "selfie": SELFIE_LEVELS, "rig": RIG_LEVELS, "phone": PHONE_LEVELS}
    table = own.get(family) or LAYOUT_LEVELS[family]
    return json.loads(json.dumps(asdict(table[level])))


def _stale(cap_dir: Path, family: str, level: str) -> bool:
    """Whether a cached capture was written with other magnitudes than the family's current ones
    (or, for a family with its own capture generator, by another version of it)."""
    try:
        info = json.loads((cap_dir / "capture.json").read_text())
        if family in OWN_CAPTURES and info.get("generator") != OWN_CAPTURES[family][3]:
            return True
    except (OSError, ValueError):
        return True
    return info.get("magnitudes") != _magnitudes(family, level)


def fringe_layout(cap_dir: Path, share: float, occluder: bool) -> Path:
    """A copy of the capture written in ``cap_dir`` with a fringe over the forehead in every view
    (vggtface.synth.fringe: the face masks cut, the hair written to ``occluder/`` unless
    ``occluder`` is false); rewritten when the capture changed. Returns the copy's folder."""
    out = cap_dir.with_name(f"{cap_dir.name}-fringe{share:g}{'' if occluder else '-masks-only'}")
    info = json.loads((cap_dir / "capture.json").read_text())
    want = {**info, "fringe": {"share": share, "occluder": occluder}}
    try:
        if json.loads((out / "capture.json").read_text()) == want:
            return out
    except (OSError, ValueError):
        pass
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(cap_dir, out)
    rng = np.random.default_rng(7)
    if occluder:
        (out / "occluder").mkdir()
    for path in sorted((out / "mask").glob("*.npy")):
        face, hair = fringe(np.load(path), share, rng)
        np.save(path, face)
        if occluder:
            np.save(out / "occluder" / path.name, hair)
    (out / "capture.json").write_text(json.dumps(want, indent=2) + "\n")
    return out


def build_family_case(
    family: str,
    name: str,
    workdir: Path,
    template_path: str | None,
    seed: int = 0,
    fusion: str = DEFAULT_PLUGINS["fusion"],
    tracks: dict | None = None,
    uv: dict | None = None,
    fringe_share: float = 0.0,
    occluder: bool = True,
):
    """A case of a layout family (vggtface.synth.families, vggtface.synth.drift): the capture is rendered, written in
    the official layout and read back through ``frames=folder``, ``uv=folder`` and
    ``geometry=npz`` (pixel centres at +0.5), exactly as a user imports the official scripts'
    outputs; ``uv``: params of that uv=folder (the bench's ``--set uv.NAME=VALUE``, e.g. the mask
    method instead of the layout's masks); ``fringe_share`` > 0: the capture with a fringe over that share
    of the face's height (:func:`fringe_layout`, its hair as occluder masks unless ``occluder`` is false).
    Returns what :func:`build_case` returns."""
    level, views, shape = FAMILY_CASES[family][name]
    tpl, tpl_cfg = _template(template_path, workdir)
    regions = {k.split("/", 1)[1]: v for k, v in tpl.items() if k.startswith("regions/")}
    cap_dir = workdir / f"{family}-{name}-{seed}"
    if not (cap_dir / "truth.npz").is_file() or _stale(cap_dir, family, level):
        hooks = {}
        if family in OWN_CAPTURES:
            cams, detail = OWN_CAPTURES[family][:2]
            hooks = {"cameras": cams(level), "detail": detail(level)}
        cap = make_capture(
            tpl["vertices"],
            tpl["faces"],
            tpl["uvs"],
            views=views,
            level="typical",
            seed=seed + 1000 * views,
            regions=regions,
            shape_scale=shape,
            **hooks,
        )
        if family in OWN_CAPTURES:
            OWN_CAPTURES[family][2](cap_dir, cap, level, seed, shape)
        elif family == "drift":
            write_drift_layout(cap_dir, cap, level, seed, shape)
        else:
            write_layout(cap_dir, cap, family, level, seed, shape)
    if fringe_share > 0:
        cap_dir = fringe_layout(cap_dir, fringe_share, occluder)
    cfg = {
        "template": tpl_cfg,
        "frames": {"plugin": "folder", "input": str(cap_dir), "views": 0},
        "geometry": {"plugin": "npz", "path": str(cap_dir / "vggt_pred.npz"), "pixel_centers": "half"},
        "uv": {"plugin": "folder", "path": str(cap_dir), **(uv or {})},
        "tracks": {"plugin": "knn-uv", **(tracks or {})},
        "fusion": {"plugin": fusion},
    }
    pipe = Pipeline(str(workdir / f"ws-{cap_dir.name}"), cfg)
    outcomes = pipe.run(["fusion"])
    inputs = {s: pipe.workspace.current(s) for s in STAGES["solve"].inputs}

    problem = from_inputs(inputs)
    with np.load(cap_dir / "truth.npz") as z:
        gt = np.asarray(z["vertices_gt"], dtype=np.float64)
        detail = np.asarray(z["detail_mm"]) if "detail_mm" in z.files else None
    keep = np.ones(problem.num_points, bool)
    if "mouth_interior" in regions:
        keep[regions["mouth_interior"]] = False
    info: dict[str, Any] = {"upstream": {o.stage: round(o.seconds, 3) for o in outcomes}}
    if detail is not None:
        info["groups"] = {"detail": detail > DETAIL_MM}
    if fringe_share > 0:  # the vertices no track reaches: under the fringe, and the rim no view sees
        info["groups"] = {**info.get("groups", {}), "untracked": ~problem.visible.any(0)}
        info.update(fringe=fringe_share, fringe_occluder=occluder)
    return problem, gt, np.asarray(tpl["faces"]), keep, info


def quick_cases():
    """Self-made problems (no template, no pipeline): for --quick."""
    out = {}
    for name, kw in {
        "quick-exact": dict(noise_px=0.0),
        "quick-noisy": dict(noise_px=0.7, outlier_fraction=0.03),
    }.items():
        case = make_case(views=12, rows=40, cols=34, seed=3, **kw)
        problem = SolveProblem(**case.arrays)
        keep = np.ones(problem.num_points, bool)
        out[name] = (problem, case.true_points, problem.faces, keep, {})
    return out


# ------------------------------------------------------------------------------- running
def check_overrides(overrides: dict[str, dict], solvers: list[str], families: tuple[str, ...] = ()) -> str | None:
    """Why ``--set`` overrides cannot apply to the solvers run (one sentence), or None: each key
    names ``tracks``, ``uv`` (the layout families' uv=folder; not the classic family's oracle),
    ``geometry`` (the classic family's oracle, its params but the level and seed the cases set)
    or a solver plugin the run uses (directly or through a variant), and each parameter one of
    its fields; a silently dropped override would bench the default as the change."""
    from pydantic import ValidationError

    used = sorted({VARIANTS.get(s, (s, {}))[0] for s in solvers})
    for solver, params in overrides.items():
        if solver == "uv" and "classic" in families:
            return (
                "--set uv.*: the classic family's UV comes from the oracle, which has no such parameters; "
                "add --family bend, blobs or drift."
            )
        if solver == "geometry":
            if not families or any(f != "classic" for f in families):
                return (
                    "--set geometry.*: only the classic family's geometry comes from the oracle (the layout families "
                    "read their backbone's npz); run it with --family classic alone."
                )
            fixed = [k for k in params if k in ("level", "seed", "capture")]
            if fixed:
                return f"--set geometry.{fixed[0]}: the bench sets it for each case; set another parameter."
        if solver == "tracks":
            model = load("tracks", "knn-uv").Params
        elif solver == "geometry":
            model = load("geometry", "oracle").Params
        elif solver == "uv":
            model = load("uv", "folder").Params
        elif solver in used:
            model = _solver(solver).Params
        else:
            return (
                f"--set {solver}.{next(iter(params), '')}: '{solver}' is not a solver of this run ({', '.join(used)}); "
                "write --set SOLVER.PARAM=VALUE with one of them, or tracks.PARAM=VALUE."
            )
        fields = model.model_fields
        bad = [k for k in params if k not in fields]
        if bad:
            return (
                f"--set {solver}.{bad[0]}: {solver} has no parameter '{bad[0]}'; it has: {', '.join(sorted(fields))}."
            )
        try:  # the values as the run will build them, before the cases are prepared
            model(**params)
        except ValidationError as exc:
            first = exc.errors()[0] if exc.errors() else {}
            loc = first.get("loc") or ()
            key = str(loc[0]) if loc and str(loc[0]) in params else next(iter(params))
            what = fields[key].description or "see vggtface plugins"
            return f"--set {solver}.{key}={params[key]}: {first.get('msg', exc)}; {what}."
    return None


def run_solver(
    label: str, problem, gt, faces, keep, samples: int, overrides: dict, groups: dict | None = None
) -> dict[str, Any]:
    """One solver (or variant) on a case, evaluated (:func:`evaluate_points`); ``groups``: vertex
    groups of the case (bool [N]) reported beside the sparse ones."""
    solver, params = VARIANTS.get(label, (label, {}))
    plugin = _solver(solver)
    pcls = plugin.Params
    kw = {**params, **overrides.get(solver, {})}
    p = pcls(**{k: v for k, v in kw.items() if k in pcls.model_fields})
    t0, c0 = time.perf_counter(), time.process_time()
    sol = plugin.solve(problem, p)
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    row = {
        "solver": label,
        "seconds": round(seconds, 3),
        "cpu_seconds": round(cpu, 3),
        "rmse_px": sol.report["rmse_px"]["after"],
    }
    groups = {**sparse_groups(problem, keep), **(groups or {})}
    row.update(evaluate_points(sol.points, gt, faces, keep, groups, samples, problem.template))
    row["iterations"] = sol.report["iterations"]
    row["final_cost"] = sol.report["costs"]["total"]["final"]
    row["warnings"] = list(sol.report.get("warnings", []))
    row["guard"] = sol.report.get("guard")
    row["fold_warning"] = fold_warning(sol.points, faces, keep, problem.template)
    return row


def fold_warning(points: np.ndarray, faces: np.ndarray, keep: np.ndarray, template: np.ndarray) -> bool:
    """Whether the mesh stage would warn of folds on these points (its quality report on the faces
    of the evaluated vertices, against the template)."""
    kept = faces[keep[faces].all(1)]
    warnings = quality_warnings(quality_report(points, kept, template, max_listed=0))
    return any(w.startswith(FOLD_WARNING) for w in warnings)


def format_table(rows: list[dict[str, Any]]) -> str:
    cols = [
        ("family", "{}"),
        ("case", "{}"),
        ("solver", "{}"),
        ("per_vertex_mm", "{:.3f}"),
        ("chamfer_mean_mm", "{:.3f}"),
        ("chamfer_median_mm", "{:.3f}"),
        ("chamfer_std_mm", "{:.3f}"),
        ("flipped_percent", "{:.2f}"),
        ("flipped_truth_folded_percent", "{:.2f}"),
        ("flipped_truth_turned_percent", "{:.2f}"),
        ("unseen2_vertices", "{}"),
        ("unseen2_per_vertex_mm", "{:.3f}"),
        ("unseen2_ring_per_vertex_mm", "{:.3f}"),
        ("unseen2_rest_per_vertex_mm", "{:.3f}"),
        ("gated2_vertices", "{}"),
        ("gated2_per_vertex_mm", "{:.3f}"),
        ("gated2_ring_per_vertex_mm", "{:.3f}"),
        ("gated2_rest_per_vertex_mm", "{:.3f}"),
        ("detail_per_vertex_mm", "{:.3f}"),
        ("rmse_px", "{:.3f}"),
        ("seconds", "{:.2f}"),
        ("cpu_seconds", "{:.2f}"),
    ]
    head = [
        "family",
        "case",
        "solver",
        "per-vertex",
        "chamfer mean",
        "median",
        "std",
        "flipped %",
        "truth folded %",
        "truth turned %",
        "n <2 views",
        "<2 views",
        "1-ring",
        ">=2 views",
        "n <2 inl.",
        "<2 inl.",
        "1-ring",
        ">=2 inl.",
        "detail",
        "RMSE px",
        "s",
        "cpu s",
    ]
    cells = [head]
    for r in rows:
        cells.append(
            [
                (fmt.format(r[k]) if r.get(k) is not None and not (isinstance(r[k], float) and np.isnan(r[k])) else "-")
                for k, fmt in cols
            ]
        )
    widths = [max(len(c[i]) for c in cells) for i in range(len(head))]
    lines = ["| " + " | ".join(c[i].ljust(widths[i]) for i in range(len(head))) + " |" for c in cells]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)


def family_summary(rows: list[dict[str, Any]], reference: str = "alternating") -> list[dict[str, Any]]:
    """Per family and solver (and ``all``): mean chamfer and per-vertex error (mm), the mean and
    worst per-case ratio of each to ``reference``'s on the same case, the mean and worst
    percentage of faces flipped against the ground truth, and the worst percentage of faces
    flipped where the ground truth neither folds nor turns them (``flipped_smooth_percent_worst``, from the
    rows' ``flipped_smooth_percent``: :func:`evaluate_points`; None for rows without it)."""
    ref = {(r.get("family", "classic"), r["case"]): r for r in rows if r["solver"] == reference}
    out = []
    fams = sorted({r.get("family", "classic") for r in rows})
    for fam in [*fams, "all"]:
        sel = [
            r
            for r in rows
            if fam in ("all", r.get("family", "classic")) and (r.get("family", "classic"), r["case"]) in ref
        ]
        for solver in dict.fromkeys(r["solver"] for r in sel):
            rs = [r for r in sel if r["solver"] == solver]
            refs = [ref[(r.get("family", "classic"), r["case"])] for r in rs]
            ratio = [r["chamfer_mean_mm"] / q["chamfer_mean_mm"] for r, q in zip(rs, refs)]
            pv = [r["per_vertex_mm"] / q["per_vertex_mm"] for r, q in zip(rs, refs)]
            flipped = [r.get("flipped_percent", float("nan")) for r in rs]
            smooth = [r["flipped_smooth_percent"] for r in rs if r.get("flipped_smooth_percent") is not None]
            out.append(
                {
                    "family": fam,
                    "solver": solver,
                    "cases": len(rs),
                    "chamfer_mean_mm": float(np.mean([r["chamfer_mean_mm"] for r in rs])),
                    "ratio_mean": float(np.mean(ratio)),
                    "ratio_worst": float(np.max(ratio)),
                    "per_vertex_mm": float(np.mean([r["per_vertex_mm"] for r in rs])),
                    "per_vertex_ratio": float(np.mean(pv)),
                    "per_vertex_ratio_worst": float(np.max(pv)),
                    "flipped_percent": float(np.mean(flipped)),
                    "flipped_percent_worst": float(np.max(flipped)),
                    "flipped_smooth_percent_worst": float(np.max(smooth)) if smooth else None,
                    "warned": sum(bool(r.get("warnings")) for r in rs),
                    "fold_warned": sum(bool(r.get("fold_warning")) for r in rs)
                    if any("fold_warning" in r for r in rs)
                    else None,
                    "seconds": float(np.mean([r["seconds"] for r in rs])),
                }
            )
    return out


TARGETS = {"ratio_mean": 0.70, "ratio_worst": 0.85, "per_vertex_ratio": 0.85, "flipped_percent_worst": 0.5}
"""Issue 25's targets per family: chamfer ratio to alternating (mean, worst case), per-vertex
ratio (mean), flipped faces (worst case, %); and no solve warning."""


def format_targets(summary: list[dict[str, Any]], solver: str) -> str:
    """One line per family: ``solver``'s figures against TARGETS (markdown; ok / NO per figure)."""
    lines = [
        f"| family | {solver}: ratio (<= {TARGETS['ratio_mean']}) | worst case (<= {TARGETS['ratio_worst']}) "
        f"| per-vertex ratio (<= {TARGETS['per_vertex_ratio']}) "
        f"| flipped % worst (<= {TARGETS['flipped_percent_worst']}) | warned (0) |",
        "|---|---|---|---|---|---|",
    ]
    for r in summary:
        if r["solver"] != solver:
            continue
        cells = [f"{r[k]:.3f} {'ok' if r[k] <= limit else 'NO'}" for k, limit in TARGETS.items()]
        warned = f"{r['warned']} {'ok' if not r['warned'] else 'NO'}"
        lines.append(f"| {r['family']} | " + " | ".join(cells) + f" | {warned} |")
    return "\n".join(lines)


def choose(summary: list[dict[str, Any]], families: list[str]) -> str | None:
    """The solver/variant whose worst family (mean ratio to the reference) among ``families`` is lowest."""
    worst: dict[str, float] = {}
    for r in summary:
        if r["family"] in families:
            worst[r["solver"]] = max(worst.get(r["solver"], 0.0), r["ratio_mean"])
    return min(worst, key=worst.get) if worst else None


def format_summary(summary: list[dict[str, Any]]) -> str:
    """The per-family table of :func:`family_summary` (markdown)."""
    lines = [
        "| family | solver | cases | chamfer mm | ratio to alternating (mean) | worst case | per-vertex mm "
        "| per-vertex ratio (mean) | worst case | flipped % (mean) | worst case | where the truth is smooth, worst "
        "| warned | fold warned | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        smooth = r.get("flipped_smooth_percent_worst")
        lines.append(
            f"| {r['family']} | {r['solver']} | {r['cases']} | {r['chamfer_mean_mm']:.3f} "
            f"| {r['ratio_mean']:.3f} | {r['ratio_worst']:.3f} | {r['per_vertex_mm']:.3f} "
            f"| {r['per_vertex_ratio']:.3f} | {r['per_vertex_ratio_worst']:.3f} | {r['flipped_percent']:.2f} "
            f"| {r['flipped_percent_worst']:.2f} "
            f"| {'-' if smooth is None else format(smooth, '.2f')} "
            f"| {r['warned']} "
            f"| {'-' if r.get('fold_warned') is None else r['fold_warned']} "
            f"| {r['seconds']:.2f} |"
        )
    return "\n".join(lines)


def print_tables(rows: list[dict[str, Any]], targets: str) -> list[dict[str, Any]]:
    """Print the rows' table and, with the reference among them, the per-family summary and the
    targets of ``targets``; returns the summary ([] without the reference)."""
    print(format_table(rows))
    if not any(r["solver"] == REFERENCE for r in rows):
        return []
    summary = family_summary(rows)
    print()
    print(format_summary(summary))
    if any(r["solver"] == targets for r in summary):
        print()
        print(format_targets(summary, targets))
    return summary


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table (mm, px, s) and the per-family summary; ``--json OUT`` writes the rows.

    Without ``--workdir`` the captures and workspaces go to a temporary folder, removed at the end."""
    made: list[Path] = []
    try:
        return _main(argv, made)
    finally:
        for folder in made:
            shutil.rmtree(folder, ignore_errors=True)


def _main(argv: list[str] | None, made: list[Path]) -> int:
    ap = argparse.ArgumentParser(prog="vggtface bench synthetic", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--family",
        dest="families",
        action="append",
        default=None,
        choices=FAMILIES,
        help=f"noise families (repeatable; default: {', '.join(CHOICE_FAMILIES)}; the held-out {HELD_OUT} "
        "only when named)",
    )
    ap.add_argument(
        "--cases",
        nargs="*",
        default=None,
        help="cases (default all): "
        + "; ".join([f"classic {', '.join(CASES)}", *(f"{fam} {', '.join(cs)}" for fam, cs in FAMILY_CASES.items())]),
    )
    ap.add_argument(
        "--solvers",
        nargs="*",
        default=None,
        help=f"solvers or variants (default: {', '.join(SOLVERS)}); variants: {', '.join(VARIANTS)}",
    )
    ap.add_argument(
        "--rows",
        nargs="+",
        default=None,
        metavar="JSON",
        help="print the tables of rows saved with --json (one or more files, e.g. runs in other work "
        "folders) instead of running",
    )
    ap.add_argument(
        "--targets",
        default="ceres-topba",
        help="the solver whose figures are checked against the issue's targets (default ceres-topba)",
    )
    ap.add_argument(
        "--variants", action="store_true", help="also run the ablation/default-choosing variants and print the choice"
    )
    ap.add_argument(
        "--hold-out",
        default=HELD_OUT,
        help=f"with --variants: the family kept out of the choice and reported on its own (default {HELD_OUT})",
    )
    ap.add_argument("--quick", action="store_true", help="small offline smoke subset on self-made problems")
    ap.add_argument("--json", dest="json_out", default=None, help="write the rows as JSON to this file")
    ap.add_argument(
        "--workdir", default=None, help="where captures and workspaces are cached (default: a temporary folder)"
    )
    ap.add_argument(
        "--template",
        default=None,
        help="FLAME template path (PLY or its folder; default: the flame-face plugin's resolution)",
    )
    ap.add_argument("--samples", type=int, default=20000, help="chamfer samples per surface")
    ap.add_argument("--seed", type=int, default=0, help="capture and noise seed")
    ap.add_argument(
        "--fusion",
        default=DEFAULT_PLUGINS["fusion"],
        help="fusion plugin of the upstream (mean or min-reprojection; default: the pipeline's)",
    )
    ap.add_argument(
        "--fringe",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="the layout families' captures with a fringe of hair over this share of the face's height in every "
        "view (0.25: a quarter): the face masks cut, the hair given as occluder masks (default 0: none)",
    )
    ap.add_argument(
        "--fringe-masks-only",
        action="store_true",
        help="with --fringe: no occluder masks, the face masks alone (as the official layout's mask/ gives them)",
    )
    ap.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="solver param override, e.g. ceres-topba.lam=0.3; tracks.NAME=VALUE sets the upstream's knn-uv "
        "params (tracks.fit=affine); uv.NAME=VALUE the layout families' uv=folder params (uv.mask=none "
        "instead of the layout's masks); geometry.NAME=VALUE the classic family's oracle geometry "
        "(geometry.scene_warp=false: without the backbone's scene warp)",
    )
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
    if args.rows:
        rows = [r for path in args.rows for r in json.loads(Path(path).read_text())]
        print_tables(rows, args.targets)
        return 0
    solvers = list(args.solvers or SOLVERS)
    unknown = [s for s in solvers if s not in (*_known(), *VARIANTS)]
    if unknown:
        print(
            f"unknown solver(s) {', '.join(unknown)}; choose from {', '.join(_known())} or a variant: "
            f"{', '.join(VARIANTS)}",
            file=sys.stderr,
        )
        return 2
    if args.variants:
        solvers += [v for v in VARIANTS if v not in solvers]
    families = list(args.families or CHOICE_FAMILIES)
    problem_with_sets = check_overrides(overrides, solvers, tuple(families) if not args.quick else ())
    if problem_with_sets:
        print(problem_with_sets, file=sys.stderr)
        return 2
    if not 0.0 <= args.fringe < 1.0 or (args.fringe_masks_only and not args.fringe):
        print("--fringe takes the fringe's share of the face's height, in [0, 1) (e.g. 0.25), and "
              "--fringe-masks-only needs it.", file=sys.stderr)
        return 2
    if args.fringe and ("classic" in families or args.quick):
        print("--fringe cuts the masks of the layout families' captures: leave out --family classic and --quick.",
              file=sys.stderr)
        return 2
    reference_cases: dict[tuple[str, str], tuple] = {}
    if args.quick:
        solvers = list(args.solvers or ("none", "ceres-ba", "ceres-topba", "joint-lm"))
        cases = {("quick", k): v for k, v in quick_cases().items()}
    else:
        import tempfile

        if args.workdir:
            workdir = Path(args.workdir)
        else:
            workdir = Path(tempfile.mkdtemp(prefix="vggtface-bench-"))
            made.append(workdir)
        workdir.mkdir(parents=True, exist_ok=True)
        template = args.template or os.environ.get("VGGTFACE_TEMPLATE")
        known = set(CASES) | {c for f in FAMILY_CASES.values() for c in f}
        bad = [c for c in (args.cases or []) if c not in known]
        if bad:
            print(f"unknown case(s) {', '.join(bad)}; choose from {', '.join(sorted(known))}", file=sys.stderr)
            return 2
        cases = {}
        for fam in families:
            names = [
                c
                for c in (args.cases or (CASES if fam == "classic" else FAMILY_CASES[fam]))
                if c in (CASES if fam == "classic" else FAMILY_CASES[fam])
            ]
            build = (
                (
                    lambda n, tr, fu=args.fusion: build_case(
                        n, workdir, template, args.seed, fu, tr, overrides.get("geometry")
                    )
                )
                if fam == "classic"
                else (
                    lambda n, tr, fu=args.fusion, fam=fam: build_family_case(
                        fam, n, workdir, template, args.seed, fu, tr, overrides.get("uv"), args.fringe,
                        not args.fringe_masks_only,
                    )
                )
            )
            for name in names:
                print(f"[bench] preparing {fam}/{name} in {workdir}", file=sys.stderr, flush=True)
                cases[(fam, name)] = build(name, overrides.get("tracks"))
                if REFERENCE in solvers:
                    reference_cases[(fam, name)] = build(name, REFERENCE_TRACKS, REFERENCE_FUSION)
    rows = []
    for (fam, name), (problem, gt, faces, keep, info) in cases.items():
        for label in solvers:
            print(f"[bench] {fam}/{name}: {label}", file=sys.stderr, flush=True)
            on = reference_cases[(fam, name)][0] if label == REFERENCE and (fam, name) in reference_cases else problem
            row = {
                "family": fam,
                "case": name,
                **run_solver(label, on, gt, faces, keep, args.samples, overrides, info.get("groups")),
            }
            if not args.quick:
                row["fusion"] = args.fusion
            row.update({k: v for k, v in info.items() if k not in ("upstream", "groups")})
            rows.append(row)
    summary = print_tables(rows, args.targets)
    if summary:
        if args.variants:
            chosen_on = [f for f in families if f != args.hold_out]
            best = choose(summary, chosen_on)
            held = [r for r in summary if r["family"] == args.hold_out and r["solver"] == best]
            print(f"\nchoice (lowest worst-family ratio on {', '.join(chosen_on)}): {best}")
            if held:
                print(
                    f"held-out family {args.hold_out}: {best} at {held[0]['ratio_mean']:.3f}x alternating (worst case "
                    f"{held[0]['ratio_worst']:.3f}x)"
                )
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(rows, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
