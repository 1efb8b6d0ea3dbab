"""``vggtface synth`` and ``vggtface demo``: a synthetic capture and an offline end-to-end run.

The demo needs no weights and no network: the template is the built-in procedural face
(unless another template plugin is chosen), the capture is rendered by ``vggtface.synth``,
and the ``oracle`` geometry and UV plugins stand in for VGGT and Pixel3DMM with their
documented, seeded error models. The geometry stages (tracks, fusion, solve, mesh) are the
real ones.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from vggtface.config import merge, parse_overrides
from vggtface.errors import UserError
from vggtface.pipeline import Pipeline
from vggtface.registry import load, make_params


DEMO_TEXTURE_SIZE = 1024
"""Texture size of the demo configuration (``--set texture.size=...`` overrides it)."""


def _template_config(template: str, sets: Iterable[str]) -> dict[str, Any]:
    cfg = merge({"template": {"plugin": template}}, parse_overrides(list(sets)))
    return cfg["template"]


def load_template_arrays(template_cfg: dict[str, Any]) -> dict[str, np.ndarray]:
    """Run a template plugin directly (no workspace) and return its arrays."""
    entry = dict(template_cfg)
    plugin = load("template", entry.pop("plugin"))
    params = make_params("template", plugin, entry)
    why = plugin.availability(params)
    if why:
        raise UserError(f"The template plugin '{plugin.name}' cannot run: {why}")
    return plugin.run({}, params).arrays


def template_record(template_cfg: dict[str, Any]) -> dict[str, Any]:
    """What a capture records of its template: the configuration (plugin and every param, so
    ``vggtface run`` can use the same one) and the plugin's identity (name, version, changed
    params, the files' checksums: :meth:`vggtface.plugin.Plugin.identity`, what the oracle
    plugins compare)."""
    entry = dict(template_cfg)
    plugin = load("template", entry.pop("plugin"))
    params = make_params("template", plugin, entry)
    return {"config": {"plugin": plugin.name, **params.model_dump(mode="json")}, "identity": plugin.identity(params)}


def make_synthetic_capture(
    out: str | Path,
    *,
    template: str = "procedural",
    template_sets: Iterable[str] = (),
    views: int = 16,
    seed: int = 0,
    size: int = 518,
) -> Path:
    """Render a synthetic capture of a deformed template into ``out`` and return the folder."""
    from vggtface.synth import make_capture, write_capture

    check_seed(seed)
    template_cfg = _template_config(template, [s for s in template_sets if s.startswith("template")])
    arrays = load_template_arrays(template_cfg)
    regions = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("regions/")}
    capture = make_capture(
        arrays["vertices"], arrays["faces"], arrays["uvs"], views=views, seed=seed, size=size, regions=regions
    )
    capture.template = template_record(template_cfg)
    out = Path(out)
    write_capture(capture, out)
    return out


def check_seed(seed: int) -> None:
    """A seed must be a non-negative integer (numpy's generators take no other)."""
    if int(seed) < 0:
        raise UserError(f"--seed {seed}: give a seed of 0 or more.")


def demo_config(
    capture_dir: Path, template_cfg: dict[str, Any], level: str, seed: int, sets: Iterable[str]
) -> dict[str, Any]:
    base = {
        "template": template_cfg,
        "frames": {"plugin": "auto", "input": str(capture_dir.resolve())},
        "geometry": {"plugin": "oracle", "level": level, "seed": seed},
        "uv": {"plugin": "oracle", "level": level, "seed": seed},
        # the synthetic views are 518 px, the face about 300 px of them: 1024^2 texels hold all
        # they show (2048, the texture stage's default, would only interpolate, at 4x the cost)
        "texture": {"size": DEMO_TEXTURE_SIZE},
    }
    return merge(base, parse_overrides([s for s in sets if not s.startswith("template")]))


def errors_mm(workspace, capture_dir: Path) -> dict[str, float]:
    """Per-vertex error of the solved vertices and chamfer of the mesh against the ground truth (mm)."""
    from vggtface.evaluation import chamfer_mm, per_vertex_error_mm, similarity_align
    from vggtface.synth import load_capture

    capture = load_capture(capture_dir)
    solve = workspace.current("solve")
    mesh = workspace.current("mesh")
    gt = np.asarray(capture.vertices_gt, np.float64)
    aligned = similarity_align(solve["points"].astype(np.float64), gt)
    pv = per_vertex_error_mm(aligned, gt)
    out = {"per_vertex_mean_mm": float(np.mean(pv)), "per_vertex_median_mm": float(np.median(pv))}
    kept = mesh["kept"]
    ch = chamfer_mm(aligned[kept], mesh["faces"], gt[kept], mesh["faces"])  # both without the mouth interior
    out.update({f"chamfer_{k}_mm": float(ch[k]) for k in ("mean", "median", "std")})
    return out


def run_demo(
    out: str | Path,
    *,
    level: str = "typical",
    views: int = 16,
    template: str = "procedural",
    sets: Iterable[str] = (),
    seed: int = 0,
    echo: Callable[[str], None] = print,
    on_event=None,
) -> dict[str, Any]:
    """Synthesise a capture in ``out/capture`` and run the pipeline in ``out/workspace``."""
    check_seed(seed)
    out = Path(out)
    sets = list(sets)
    template_cfg = _template_config(template, [s for s in sets if s.startswith("template")])
    capture_dir = out / "capture"
    t0 = time.perf_counter()
    if not (capture_dir / "synthetic.npz").exists():
        echo(f"synthesising a {views}-view capture ({template} template) in {capture_dir} ...")
        make_synthetic_capture(
            capture_dir,
            template=template,
            template_sets=[s for s in sets if s.startswith("template")],
            views=views,
            seed=seed,
        )
    echo(f"running the pipeline (oracle backbone and UV at noise level '{level}') in {out / 'workspace'}:")
    pipe = Pipeline(out / "workspace", demo_config(capture_dir, template_cfg, level, seed, sets), on_event=on_event)
    outcomes = pipe.run()
    total = time.perf_counter() - t0
    errs = errors_mm(pipe.workspace, capture_dir)
    echo("errors against the ground truth (after similarity alignment):")
    for key, value in errs.items():
        echo(f"  {key:<24} {value:8.3f}")
    mesh = pipe.workspace.current("mesh")
    for name in mesh.files():
        if name.startswith("mesh."):
            echo(f"  output: {mesh.file_path(name)}")
    echo(f"done in {total:.1f} s; inspect with: vggtface inspect {out / 'workspace'}")
    return {
        "errors": errs,
        "stages": {o.stage: {"plugin": o.plugin, "status": o.status, "seconds": o.seconds} for o in outcomes},
    }
