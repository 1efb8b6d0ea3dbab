"""``vggtface bench models``: both networks at their released sizes, with random weights, on real
photos through every stage to the mesh; seconds and peak memory per stage.

Weights (``--sizes real``, the default): VGGT in the released 1B layout (our network at the
``vggt-1b`` preset, its names and shapes checked against ``vggt_1b_state_dict_shapes.json``;
random, except that the camera head's rotation and fields of view come from its last bias alone:
the identity and 1.2 rad, since a random field of view at or below zero is an infinite focal length)
written to a safetensors file for ``geometry.weights=``; Pixel3DMM in the base configuration
(``pixel3dmm_base_config.json``, names and shapes checked against its shapes file) written as a
Lightning-layout checkpoint for ``uv.checkpoint=``, read through the plugin's safe loader.
``--sizes tiny`` uses the tiny networks recorded in the reference folder instead.

Runs, each in its own subprocess so that its peak is its own:

- ``pipeline``: ``--views`` photos, every stage up to ``--until`` in one process, as
  ``vggtface run`` does (a network stays in the model cache after its stage). Before each stage
  the process's peak-RSS counter is reset (``/proc/self/clear_refs``); after it the peak
  (``VmHWM``) is read, so a stage's peak includes what earlier stages still hold.
- ``uv``: the UV stage alone at ``--uv-views`` views (frames first, not measured).

Random weights make the geometry meaningless: the solve may reject every track or end
degenerate. The table says so: a stage that fails shows its error, and the stages after it are
run once more with the solve's track gates open (``solve.max_reproj_error=0``,
``solve.min_inliers=1``, ``solve.adaptive_gate=0``), marked ``relaxed``, so that every later stage
still runs at real size; warnings are counted per stage and the first one is shown. The face
mask is ``uv.mask=none`` (pyfacer's weights are not assumed to be at hand).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from vggtface import api
from vggtface.errors import UserError
from vggtface.memory import available_mb, mib, proc_kib, reset_peak
from vggtface.plugins.pixel3dmm.spec import spec_from_config
from vggtface.plugins.vggt.config import PRESETS

RELAXED = ["solve.max_reproj_error=0", "solve.min_inliers=1", "solve.adaptive_gate=0"]
"""Solve gates opened after a failure on meaningless geometry, so that the later stages run."""


def shared_dir() -> Path:
    root = Path(__file__).resolve().parents[2]
    return Path(os.environ.get("VGGTFACE_SHARED", root.parent / "shared")).resolve()


# weights --------------------------------------------------------------------------------------
def write_vggt_1b(shapes_file: Path, out: Path, seed: int = 0) -> dict[str, Any]:
    """Random VGGT weights in the released layout (depth branch: aggregator, camera and depth heads)."""
    import torch
    from safetensors.torch import save_file

    from vggtface.plugins.vggt.model import build_model, init_random_

    official = json.loads(shapes_file.read_text())
    model = build_model(PRESETS["vggt-1b"], point_head=False)
    ours = {k: list(v.shape) for k, v in model.state_dict().items()}
    wrong = [k for k, s in ours.items() if official.get(k) != s]
    others = sorted({k.split(".", 1)[0] for k in official if k not in ours})
    if wrong:
        raise RuntimeError(f"our VGGT-1B differs from {shapes_file.name} at {wrong[:3]}")
    model = init_random_(model, seed=seed)
    with torch.no_grad():  # a camera the later stages can use: a zero field of view is an infinite focal length
        fc2 = model.camera_head.pose_branch.fc2
        fc2.weight[3:] = 0  # rotation and fields of view from the bias alone; translations stay random
        fc2.bias[3:] = torch.tensor([0.0, 0.0, 0.0, 0.25, 0.3, 0.3])  # x 4 steps: identity, fields of view 1.2 rad
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(out))
    return {"tensors": len(ours), "values": sum(v.numel() for v in model.state_dict().values()),
            "file_mb": round(out.stat().st_size / 2**20, 1), "official_modules_not_built": others}


def write_pixel3dmm(config_file: Path, shapes_file: Path, out: Path, seed: int = 0) -> dict[str, Any]:
    """Random Pixel3DMM UV weights for a stored config, as a Lightning-layout checkpoint (the config
    a plain dict), with the tensors a real checkpoint holds that the UV path never reads."""
    import torch

    from vggtface.plugins.pixel3dmm.network import Pixel3DMMUVNet

    cfg = json.loads(config_file.read_text())["cfg"]
    official = json.loads(shapes_file.read_text())["state_dict"]
    torch.manual_seed(seed)
    net = Pixel3DMMUVNet(spec_from_config(cfg))
    with torch.no_grad():
        for name, p in net.named_parameters():
            if name == "view_embed":
                p.normal_(0, 0.25)
    state = {f"net.{k}": v for k, v in net.state_dict().items()}
    wrong = [k for k, v in state.items() if official.get(k) != list(v.shape)]
    if wrong:
        raise RuntimeError(f"our Pixel3DMM network differs from {shapes_file.name} at {wrong[:3]}")
    for key, shape in official.items():
        if key not in state:
            state[key] = torch.zeros(shape)
    torch.save({"epoch": 0, "global_step": 0, "hparams_name": "kwargs", "hyper_parameters": {"cfg": cfg},
                "state_dict": state}, str(out))
    return {"tensors": len(state), "values": sum(v.numel() for v in state.values()),
            "file_mb": round(out.stat().st_size / 2**20, 1)}


# one measured run -----------------------------------------------------------------------------
def _outputs(artifact) -> str:
    parts = []
    for name in artifact.names():
        arr = artifact.array(name)
        parts.append(f"{name} {arr.dtype}{list(artifact.shape(name))}")
    return "; ".join(parts)


def run_pipeline(spec: dict[str, Any]) -> list[dict[str, Any]]:
    """Run the stages of ``spec`` in this process; one row per stage (see the module docstring)."""
    if spec.get("threads"):
        import torch

        torch.set_num_threads(int(spec["threads"]))
    rows: list[dict[str, Any]] = []
    state: dict[str, Any] = {}
    tag = {"run": spec["run"], "relaxed": False}

    def on_event(stage: str, outcome, message: str) -> None:
        if outcome is None and message.startswith("warning:"):
            row = next((r for r in reversed(rows) if r["stage"] == stage), None)
            if row is not None:
                row["warnings"] += 1
                row.setdefault("first_warning", message.split(":", 2)[-1].strip())
            return
        if outcome is None:
            state.update(stage=stage, start=time.perf_counter(), reset=reset_peak())
            return
        if tag["relaxed"] and outcome.status == "cached":
            return  # the stages before the failed one, reused from the cache
        peak = proc_kib("VmHWM") if outcome.status == "ran" and state.get("reset") else None
        rows.append({**tag, "stage": stage, "plugin": outcome.plugin, "status": outcome.status,
                     "seconds": round(outcome.seconds, 2) if outcome.status == "ran" else None,
                     "peak_rss_mb": mib(peak), "rss_after_mb": mib(proc_kib("VmRSS")),
                     "outputs": _outputs(outcome.artifact), "warnings": 0})

    def attempt(sets: list[str]) -> str | None:
        state.clear()
        try:
            if spec["mode"] == "uv":
                api.run(spec["photos"], spec["workspace"], sets=sets, until="frames")
                api.run_stage("uv", spec["workspace"], sets=sets, on_event=on_event)
            else:
                api.run(spec["photos"], spec["workspace"], sets=sets, until=spec["until"], on_event=on_event)
        except UserError as exc:
            peak = proc_kib("VmHWM") if state.get("reset") else None
            rows.append({**tag, "stage": state.get("stage", "?"), "plugin": "", "status": "failed",
                         "seconds": round(time.perf_counter() - state.get("start", time.perf_counter()), 2),
                         "peak_rss_mb": mib(peak), "rss_after_mb": mib(proc_kib("VmRSS")),
                         "outputs": "", "warnings": 0, "error": str(exc).splitlines()[0]})
            return state.get("stage", "?")
        return None

    failed = attempt(spec["sets"])
    if failed == "solve" and spec["mode"] == "pipeline":
        tag["relaxed"] = True
        attempt(spec["sets"] + RELAXED)
    return rows


def _child(spec: dict[str, Any], timeout: float | None) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "vggtface.bench.models", "--worker", json.dumps(spec)]
    env = dict(os.environ, VGGTFACE_QUIET="1")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout} s"}
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return {"error": " | ".join(tail) or f"exit code {proc.returncode}"}
    return json.loads(lines[-1])


def _worker(spec: dict[str, Any]) -> dict[str, Any]:
    if spec["mode"] == "weights":
        ref = Path(spec["reference"])
        work = Path(spec["work"])
        return {
            "vggt": write_vggt_1b(ref / "vggt" / "vggt_1b_state_dict_shapes.json", work / "vggt_1b_random.safetensors"),
            "pixel3dmm": write_pixel3dmm(ref / "pixel3dmm" / "pixel3dmm_base_config.json",
                                         ref / "pixel3dmm" / "pixel3dmm_base_state_dict_shapes.json",
                                         work / "pixel3dmm_base_random.ckpt"),
        }
    return {"rows": run_pipeline(spec)}


# the table -----------------------------------------------------------------------------------
def _fmt(value: Any) -> str:
    if value is None or value == "":
        return "-"
    if isinstance(value, bool):
        return "yes" if value else ""
    if isinstance(value, float):
        return f"{value:.1f}" if abs(value) >= 10 else f"{value:.2f}"
    return str(value)


def format_table(rows: list[dict[str, Any]]) -> str:
    """Plain-text table of the rows, then each row's outputs, warnings and errors."""
    cols = ["run", "stage", "plugin", "status", "relaxed", "seconds", "peak_rss_mb", "rss_after_mb", "warnings"]
    body = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) if body else len(c) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(b, widths)) for b in body]
    for r in rows:
        where = f"{r['run']}/{r['stage']}{' (relaxed)' if r.get('relaxed') else ''}"
        if r.get("outputs"):
            lines.append(f"{where}: {r['outputs']}")
        if r.get("error"):
            lines.append(f"{where}: FAILED: {r['error']}")
        if r.get("first_warning"):
            lines.append(f"{where}: warning: {r['first_warning']}")
    return "\n".join(lines)


def parse_args(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="vggtface bench models", description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="real", choices=["real", "tiny"],
                    help="real: VGGT-1B and Pixel3DMM base with random weights; tiny: the reference's tiny networks")
    ap.add_argument("--photos", default=None, help="folder of photos (default: SHARED/data/nersemble_example1)")
    ap.add_argument("--template", default=None, help="template mesh (default: SHARED/data/flame_face/...ply)")
    ap.add_argument("--views", type=int, default=4, help="views of the whole-pipeline run (0: skip it)")
    ap.add_argument("--uv-views", type=int, default=16, help="views of the UV-stage-alone run (0: skip it)")
    ap.add_argument("--until", default="mesh", help="last stage of the pipeline run")
    ap.add_argument("--device", default="cpu", help="torch device of both networks")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra stage.param=value (repeatable)")
    ap.add_argument("--work", default=None, help="folder for weights and workspaces (default: a temporary one)")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per run")
    ap.add_argument("--json", dest="json_out", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def main(argv: list[str]) -> int:
    """Entry point of ``vggtface bench models``; returns the exit code (1 if a run crashed)."""
    args = parse_args(list(argv))
    if args.worker:
        print(json.dumps(_worker(json.loads(args.worker))), flush=True)
        return 0
    shared = shared_dir()
    ref = shared / "reference"
    photos = args.photos or str(shared / "data" / "nersemble_example1")
    template = args.template or str(shared / "data" / "flame_face" / "flame_face_template.ply")
    for need in (Path(photos), Path(template), ref):
        if not need.exists():
            print(f"error: {need} does not exist (set VGGTFACE_SHARED, --photos, --template)", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory(prefix="vggtface-bench-models-") as tmp:
        work = Path(args.work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        info: dict[str, Any] = {"sizes": args.sizes}
        if args.sizes == "real":
            free = available_mb()
            print(f"writing random weights into {work} (memory available: {_fmt(free)} MB) ...", file=sys.stderr)
            made = _child({"mode": "weights", "reference": str(ref), "work": str(work)}, args.timeout)
            if "error" in made:
                print(f"error: writing the weights failed: {made['error']}", file=sys.stderr)
                return 1
            info["weights"] = made
            models = [f"geometry.weights={work / 'vggt_1b_random.safetensors'}", "geometry.preset=vggt-1b",
                      f"uv.checkpoint={work / 'pixel3dmm_base_random.ckpt'}"]
        else:
            models = [f"geometry.weights={ref / 'vggt' / 'vggt_tiny_weights.safetensors'}",
                      f"geometry.preset={ref / 'vggt' / 'vggt_tiny_config.json'}",
                      f"uv.checkpoint={ref / 'pixel3dmm' / 'pixel3dmm_tiny.ckpt'}"]
        common = [f"template.path={template}", f"geometry.device={args.device}", f"uv.device={args.device}",
                  "uv.mask=none", *models, *args.sets]
        rows: list[dict[str, Any]] = []
        code = 0
        for run, views, mode in (("pipeline", args.views, "pipeline"), ("uv", args.uv_views, "uv")):
            if views <= 0:
                continue
            print(f"running {run} at {views} views ...", file=sys.stderr, flush=True)
            spec = {"mode": mode, "run": f"{run}-{views}v", "photos": photos, "until": args.until,
                    "workspace": str(work / f"ws-{run}-{views}"), "sets": [*common, f"frames.views={views}"],
                    "threads": args.threads}
            got = _child(spec, args.timeout)
            if "error" in got:
                code = 1
                rows.append({"run": spec["run"], "stage": "?", "status": "crashed", "error": got["error"]})
            else:
                rows += got["rows"]
        print(format_table(rows))
        if args.json_out:
            Path(args.json_out).write_text(json.dumps({**info, "rows": rows}, indent=1))
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
