"""`vggtface bench uv-precision`: Pixel3DMM UV maps under autocast against float32, on real photos.

    vggtface bench uv-precision [--views 4] [--device cpu] [--config tiny|base]

Networks: the tiny network recorded from the official code (its checkpoint in the reference
folder), or the base configuration with seeded random weights (``--config base``). Inputs: the
centre squares of the first ``--views`` NeRSemble photos at 512 px, as the frames and uv stages
make them. For each precision the plugin's ``predict_uv`` (mirror ensemble on) is compared with
float32: max, 99th percentile and mean of |delta uv| (UV units, [0, 1]), and seconds. CPU runs
bfloat16 only (float16 autocast needs CUDA or MPS). Needs the shared development data
(VGGTFACE_SHARED, default ../shared).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from vggtface.plugins.pixel3dmm.ensemble import predict_uv
from vggtface.plugins.pixel3dmm.loader import build_network, load_network
from vggtface.plugins.pixel3dmm.preprocess import network_input
from vggtface.plugins.pixel3dmm.spec import spec_from_config


def shared_root() -> Path:
    return Path(os.environ.get("VGGTFACE_SHARED", Path(__file__).resolve().parents[2].parent / "shared")).resolve()


def centre_squares(folder: Path, count: int) -> np.ndarray:
    """uint8 [count, S, S, 3]: the centre squares of the first ``count`` photos (sorted names)."""
    from PIL import Image

    out = []
    for path in sorted(folder.glob("*.png"))[:count]:
        im = np.asarray(Image.open(path).convert("RGB"))
        s = min(im.shape[:2])
        y, x = (im.shape[0] - s) // 2, (im.shape[1] - s) // 2
        out.append(im[y : y + s, x : x + s])
    return np.stack(out)


def network(kind: str, shared: Path):
    import torch

    from vggtface.plugins.pixel3dmm.network import Pixel3DMMUVNet

    ref = shared / "reference" / "pixel3dmm"
    if kind == "tiny":
        return load_network(ref / "pixel3dmm_tiny.ckpt").net
    cfg = json.loads((ref / "pixel3dmm_base_config.json").read_text())["cfg"]
    torch.manual_seed(0)
    state = {f"net.{k}": v for k, v in Pixel3DMMUVNet(spec_from_config(cfg)).state_dict().items()}
    return build_network(cfg, state).net


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vggtface bench uv-precision", description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--config", default="tiny", choices=["tiny", "base"])
    args = ap.parse_args(argv)
    shared = shared_root()
    x = network_input(centre_squares(shared / "data" / "nersemble_example1", args.views))
    net = network(args.config, shared).to(args.device)
    precisions = ["float32", "bfloat16"] + (["float16"] if args.device.startswith(("cuda", "mps")) else [])
    results = {}
    for precision in precisions:
        t0 = time.perf_counter()
        results[precision] = predict_uv(net, x, args.device, batch_size=2, precision=precision)
        seconds = time.perf_counter() - t0
        d = np.abs(results[precision] - results["float32"])
        print(f"{args.config} {args.device} {args.views} views {precision:<8} {seconds:7.1f} s  |duv| max {d.max():.2e}"
              f"  p99 {np.percentile(d, 99):.2e}  mean {d.mean():.2e}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
