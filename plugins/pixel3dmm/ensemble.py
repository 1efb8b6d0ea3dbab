"""Run the UV network over views with the official mirror ensemble and output range.

The network takes ``tar_rgb`` [B, 1, 512, 512, 3] (RGB in [0, 1]; each view its own sample on
the batch axis, view slot 0) and returns the raw UV map [B, 1, 2, 512, 512] in about [-1, 1].
Mirror ensemble, as the official inference: a second pass on the image flipped along W; its
map is flipped back along W and its u replaced by ``MIRROR_U_OFFSET - u`` (the template's UV
layout mirrors about u = 0.0075, not 0); the two are averaged, then mapped to [0, 1] by
clamp((uv + 1) / 2, 0, 1) and put channel-last [B, H, W, 2] (u, v).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from vggtface.progress import progress

MIRROR_U_OFFSET = 2 * 0.0075
"""u of the mirrored prediction becomes MIRROR_U_OFFSET - u (in the network's [-1, 1] units)."""

PRECISIONS = ("float32", "bfloat16", "float16")


def ensemble_uv(direct: Any, mirrored: Any) -> Any:
    """[B, H, W, 2] in [0, 1] from raw maps [B, 1, 2, H, W] of the image and of its W-flip (not flipped back)."""
    import torch

    back = torch.flip(mirrored, dims=[4]).clone()
    back[:, :, 0] = MIRROR_U_OFFSET - back[:, :, 0]
    return to_unit_range((direct + back) / 2)


def to_unit_range(uv: Any) -> Any:
    """[B, 1, 2, H, W] in about [-1, 1] -> [B, H, W, 2] in [0, 1] (clamped)."""
    import torch

    return torch.clamp((uv[:, 0] + 1) / 2, 0, 1).permute(0, 2, 3, 1)


def autocast_context(device: str, precision: str):
    """``torch.autocast`` for bfloat16 / float16 (float32: no autocast). float16 needs CUDA or MPS."""
    import contextlib

    import torch

    if precision == "float32":
        return contextlib.nullcontext()
    kind = device.split(":")[0]
    if precision == "float16" and kind == "cpu":
        raise ValueError("float16 autocast needs a CUDA or MPS device; use bfloat16 or float32 on the CPU")
    return torch.autocast(device_type=kind, dtype=getattr(torch, precision))


def predict_uv(
    net: Callable[[Any], Any], images: np.ndarray, device: str = "cpu", batch_size: int = 4, mirror: bool = True,
    precision: str = "float32",
) -> np.ndarray:
    """UV maps float32 [V, H, W, 2] in [0, 1] for network inputs float32 [V, H, W, 3] in [0, 1].

    Views go on the network's batch axis, ``batch_size`` at a time; the direct and mirrored
    images of a batch go through in one call. The progress bar counts images.
    """
    import torch

    out = np.empty(images.shape[:3] + (2,), dtype=np.float32)
    n = len(images)
    steps = progress(range(0, n, batch_size), "uv: Pixel3DMM (images)", total=n,
                     weight=lambda s0: min(n, s0 + batch_size) - s0)
    for start in steps:
        x = torch.from_numpy(np.ascontiguousarray(images[start : start + batch_size])).to(device)[:, None]
        b = x.shape[0]
        with torch.inference_mode(), autocast_context(device, precision):
            if mirror:
                both = net(torch.cat([x, torch.flip(x, dims=[3])], dim=0)).float()
                uv = ensemble_uv(both[:b], both[b:])
            else:
                uv = to_unit_range(net(x).float())
        out[start : start + b] = uv.float().cpu().numpy()
    return out
