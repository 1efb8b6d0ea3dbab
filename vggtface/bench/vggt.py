"""``vggtface bench vggt``: seconds and peak memory of one VGGT forward pass (random weights).

Each configuration (views x mode x dtype) runs in a fresh subprocess so that its peak memory
is its own. Memory on CPU is resident memory read from /proc/self/status: "model" = RSS after
the model is built minus RSS before, "activation" = peak RSS during the forward pass (the
peak counter is reset after the build) minus RSS after the build. On CUDA the same split is
taken from torch.cuda's allocator statistics.

Modes: ``lean`` keeps only the aggregator layers the heads read and runs the dense head
``--frames-chunk`` frames at a time (what the plugin does); ``keep-all`` keeps all layers and
runs the dense head 8 frames at a time, as the official implementation does.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from typing import Any

from vggtface.device import pick_device
from vggtface.memory import mib, proc_kib, reset_peak
from vggtface.plugins.vggt.config import resolve_config

KEEP_ALL_CHUNK = 8  # the official DPT head's default frames_chunk_size


def run_one(spec: dict[str, Any]) -> dict[str, Any]:
    """Measure one configuration in this process; returns a row of the table."""
    import torch

    from vggtface.plugins.vggt.model import build_model, init_random_  # pulls torch

    cfg = resolve_config(spec["preset"])
    device = pick_device(spec["device"])
    dtype = getattr(torch, spec["dtype"])
    if spec.get("threads"):
        torch.set_num_threads(int(spec["threads"]))
    cuda = device == "cuda"
    # CUDA: float32 weights under autocast (as the plugin runs); elsewhere: weights in ``dtype``
    autocast = dtype if cuda and dtype != torch.float32 else None
    build_dtype = torch.float32 if cuda else dtype
    rss0 = proc_kib("VmRSS")
    gpu0 = torch.cuda.memory_allocated() if cuda else 0
    model = init_random_(build_model(cfg, point_head=False), device=device, dtype=build_dtype)
    if cuda:
        torch.cuda.synchronize()
    rss1 = proc_kib("VmRSS")
    gpu1 = torch.cuda.memory_allocated() if cuda else 0
    params = sum(p.numel() for p in model.parameters())
    row: dict[str, Any] = {
        "preset": spec["preset"],
        "device": device,
        "dtype": spec["dtype"],
        "views": spec["views"],
        "mode": spec["mode"],
        "params_million": round(params / 1e6, 1),
        "param_mb": round(sum(p.numel() * p.element_size() for p in model.parameters()) / 2**20, 1),
        "model_mb": mib(rss1 - rss0) if rss0 and rss1 else None,
    }
    if cuda:
        row["model_gpu_mb"] = round((gpu1 - gpu0) / 2**20, 1)
    if spec["mode"] == "build":
        return row
    size = int(spec["size"])
    gen = torch.Generator(device="cpu").manual_seed(0)
    images = torch.rand(1, spec["views"], 3, size, size, generator=gen).to(device)
    keep_all = spec["mode"] == "keep-all"
    chunk = KEEP_ALL_CHUNK if keep_all else int(spec["frames_chunk"])
    kwargs = dict(keep_all=keep_all, frames_chunk=chunk, autocast_dtype=autocast)
    with torch.inference_mode():
        warmup = spec.get("warmup")
        for _ in range(int(warmup) if warmup is not None else int(cuda)):
            model(images, **kwargs)
        if cuda:
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
            base = torch.cuda.memory_allocated()
        rss_before = proc_kib("VmRSS")
        reset = reset_peak()
        t0, c0 = time.perf_counter(), time.process_time()
        out = model(images, **kwargs)
        if cuda:
            torch.cuda.synchronize()
        seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
        peak = proc_kib("VmHWM")
    row["seconds"] = round(seconds, 2)
    row["cpu_seconds"] = round(cpu_seconds, 2)  # all threads; steadier than wall time on a busy machine
    row["peak_rss_mb"] = mib(peak) if peak else None
    row["activation_mb"] = mib(peak - rss_before) if peak and rss_before and reset else None
    if cuda:
        row["peak_gpu_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
        row["activation_gpu_mb"] = round((torch.cuda.max_memory_allocated() - base) / 2**20, 1)
    row["finite_depth"] = bool(torch.isfinite(out["depth"]).all())
    return row


def _run_subprocess(spec: dict[str, Any], timeout: float | None) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "vggtface.bench.vggt", "--worker", json.dumps(spec)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return {**spec, "error": " | ".join(tail) or f"exit code {proc.returncode}"}
    return json.loads(lines[-1])


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.1f}" if abs(value) >= 10 else f"{value:.2f}"
    return str(value)


def format_table(rows: list[dict[str, Any]]) -> str:
    """A plain-text table plus lean/keep-all ratios per view count."""
    cols = ["preset", "device", "dtype", "views", "mode", "seconds", "cpu_seconds"]
    cols += ["model_mb", "activation_mb", "peak_rss_mb"]
    if any("peak_gpu_mb" in r for r in rows):
        cols += ["model_gpu_mb", "activation_gpu_mb", "peak_gpu_mb"]
    if any("error" in r for r in rows):
        cols.append("error")
    body = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) if body else len(c) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(b, widths)) for b in body]
    key = "activation_gpu_mb" if any("activation_gpu_mb" in r for r in rows) else "activation_mb"
    for preset, dtype, views in sorted({(r["preset"], r["dtype"], r["views"]) for r in rows if "error" not in r}):
        pair = {r["mode"]: r for r in rows if (r["preset"], r["dtype"], r["views"]) == (preset, dtype, views)}
        lean, full = pair.get("lean"), pair.get("keep-all")
        if lean and full and lean.get(key) and full.get(key):
            cpu = ""
            if lean.get("cpu_seconds") and full.get("cpu_seconds"):
                cpu = f", cpu time {lean['cpu_seconds'] / full['cpu_seconds']:.2f}x"
            lines.append(
                f"{preset} {dtype} {views} views: lean/keep-all activation {lean[key] / full[key]:.0%}, "
                f"time {lean['seconds'] / full['seconds']:.2f}x{cpu}"
            )
    builds = {r["dtype"]: r for r in rows if r.get("mode") == "build" and r.get("model_mb")}
    if "float32" in builds and len(builds) > 1:
        for dt, r in builds.items():
            if dt != "float32":
                lines.append(f"model memory {dt} / float32: {r['model_mb'] / builds['float32']['model_mb']:.0%}")
    return "\n".join(lines)


def parse_args(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="vggtface bench vggt", description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="vggt-1b", help="vggt-1b (released sizes), tiny, or a config JSON path")
    ap.add_argument("--views", type=int, nargs="+", default=[2, 4], help="view counts to measure")
    ap.add_argument("--size", type=int, default=518, help="square input size in pixels")
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda", "mps"])
    ap.add_argument(
        "--dtype",
        nargs="+",
        default=["float32"],
        choices=["float32", "bfloat16", "float16"],
        help="weights precision on CPU; autocast precision on CUDA",
    )
    ap.add_argument("--mode", default="both", choices=["lean", "keep-all", "both"])
    ap.add_argument("--frames-chunk", type=int, default=2, help="dense-head frames per pass in lean mode")
    ap.add_argument("--build-only", action="store_true", help="only measure the memory of the built model")
    ap.add_argument("--warmup", type=int, default=None, help="untimed passes first (default: 1 on CUDA, 0 elsewhere)")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    ap.add_argument("--in-process", action="store_true", help="no subprocesses (peaks are then not independent)")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per configuration")
    ap.add_argument("--json", dest="json_out", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def main(argv: list[str]) -> int:
    """Entry point of ``vggtface bench vggt``; returns the exit code."""
    args = parse_args(list(argv))
    if args.worker:
        print(json.dumps(run_one(json.loads(args.worker))), flush=True)
        return 0
    modes = ["build"] if args.build_only else (["lean", "keep-all"] if args.mode == "both" else [args.mode])
    specs = []
    for dtype in args.dtype:
        for views in [0] if args.build_only else args.views:
            for mode in modes:
                specs.append(
                    {
                        "preset": args.preset, "views": views, "mode": mode, "dtype": dtype,
                        "device": args.device, "size": args.size, "frames_chunk": args.frames_chunk,
                        "threads": args.threads,
                        "warmup": args.warmup,
                    }
                )  # fmt: skip
    rows = []
    for spec in specs:
        try:
            row = run_one(spec) if args.in_process else _run_subprocess(spec, args.timeout)
        except subprocess.TimeoutExpired:
            row = {**spec, "error": f"timed out after {args.timeout} s"}
        rows.append(row)
        print(f"  measured {row.get('views')} views {row.get('mode')} {row.get('dtype')}: "
              f"{row.get('seconds', '-')} s", file=sys.stderr, flush=True)  # fmt: skip
    print(format_table(rows))
    if args.json_out:
        with open(args.json_out, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
