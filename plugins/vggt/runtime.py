"""Running the backbone: precision choice (the device: :func:`vggtface.device.pick_device`), the
per-process model cache, inference.

Precision: on CUDA the aggregator runs under bfloat16 autocast where the GPU supports it
(float16 otherwise) with float32 weights; on CPU and MPS everything is float32 unless the
weights themselves are stored in a lower precision (``dtype=bfloat16/float16``), in which case
the network computes in that precision. Outputs are always float32.
"""

from __future__ import annotations

import numpy as np

from vggtface.errors import UserError
from vggtface.model_cache import cached_model

from .config import VGGTConfig
from .weights import load_into

_DTYPES = {"float32": "float32", "bfloat16": "bfloat16", "float16": "float16"}


def pick_precision(dtype: str, device: str):
    """(weights dtype, autocast dtype or None) for a params dtype and a device."""
    import torch

    if dtype in ("auto", "float32"):
        weights = torch.float32
        autocast = None
        if dtype == "auto" and device.split(":")[0] == "cuda":  # cuda or cuda:N
            autocast = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return weights, autocast
    if dtype not in _DTYPES:
        raise UserError(f"Parameter 'dtype' must be auto, float32, bfloat16 or float16, not '{dtype}'.")
    return getattr(torch, dtype), None


def load_model(cfg: VGGTConfig, weights_file, identity: str, device: str, weights_dtype, point_head: bool):
    """The network with checkpoint weights on ``device``, from the per-process model cache
    (:mod:`vggtface.model_cache`, kind ``vggt``): a worker running capture after capture loads
    it once; another key (weights, device, dtype, preset, head) replaces it."""
    from .model import build_model  # pulls torch

    key = (repr(cfg), identity, str(weights_file), device, str(weights_dtype), point_head)

    def load():
        model = build_model(cfg, point_head=point_head)
        load_into(model, weights_file, dtype=weights_dtype)
        return model.to(device).eval()

    return cached_model("vggt", key, load)


def predict(model, images, device: str, autocast_dtype=None, frames_chunk: int = 2) -> dict[str, np.ndarray]:
    """Run the network on images [V,3,h,w] in [0,1]; float32 numpy outputs per view.

    Keys: depth [V,h,w], depth_conf [V,h,w], extrinsic [V,3,4], intrinsic_vggt [V,3,3]
    (integer pixel centres), and world_points / world_points_conf with a point head.
    """
    import torch

    with torch.inference_mode():
        out = model(images[None].to(device), frames_chunk=frames_chunk, autocast_dtype=autocast_dtype)
    result = {
        "depth": out["depth"][0, ..., 0],
        "depth_conf": out["depth_conf"][0],
        "extrinsic": out["extrinsic"][0],
        "intrinsic_vggt": out["intrinsic"][0],
    }
    if "world_points" in out:
        result["world_points"] = out["world_points"][0]
        result["world_points_conf"] = out["world_points_conf"][0]
    return {k: v.float().cpu().numpy().astype(np.float32) for k, v in result.items()}


def to_project_intrinsics(intrinsic_vggt: np.ndarray) -> np.ndarray:
    """VGGT intrinsics (pixel centres at integers) -> the project's (+0.5 centres).

    A pixel (col, row) sits at (col, row) for VGGT and at (col + 0.5, row + 0.5) here, so
    pixel coordinates, and with them the principal point, shift by +0.5; focal lengths stay.
    """
    k = np.array(intrinsic_vggt, dtype=np.float32, copy=True)
    k[..., 0, 2] += 0.5
    k[..., 1, 2] += 0.5
    return k
