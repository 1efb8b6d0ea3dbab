"""Run Pixel3DMM's UV network with the official mirror ensemble and output range mapping.

The network (``system.net`` of the official package) takes ``{"tar_rgb": [B,1,H,W,3]}`` (RGB in
[0,1]) and returns ``(outputs, conf)`` with ``outputs["uv_map"]`` of shape [B,1,2,H,W] in about
[-1, 1]. Mirror ensemble, as the official inference: predict the horizontally flipped image,
flip the prediction back, negate its u channel and add 2 x 0.0075, average with the direct
prediction. Then map to [0, 1] with (x + 1) / 2 and clamp.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from vggtface.progress import progress

MIRROR_U_OFFSET = 2 * 0.0075
"""Added to the negated u of the mirrored prediction (the template's UV layout is not exactly
symmetric about u = 0 in the network's [-1, 1] range)."""


def _uv_map(net: Callable[[dict], Any], x: Any) -> Any:
    out = net({"tar_rgb": x})
    if isinstance(out, (tuple, list)):
        out = out[0]
    uv = out["uv_map"]
    if uv.ndim != 5 or uv.shape[2] != 2:
        raise ValueError(f"the network returned uv_map of shape {list(uv.shape)}, expected [B,1,2,H,W]")
    return uv


def predict_uv(
    net: Callable[[dict], Any], images: np.ndarray, device: str = "cpu", batch_size: int = 4, mirror: bool = True
) -> np.ndarray:
    """UV maps float32 [V,H,W,2] in [0,1] for network inputs float32 [V,H,W,3] in [0,1].

    Views are batched along the network's batch axis (one view per sample, as the official
    scripts run it); the direct and mirrored images of a batch go through in one call.
    """
    import torch

    out = np.empty(images.shape[:3] + (2,), dtype=np.float32)
    n = len(images)
    for start in progress(range(0, n, batch_size), "uv: Pixel3DMM (images)", total=n, weight=lambda s0: min(n, s0 + batch_size) - s0):
        x = torch.from_numpy(np.ascontiguousarray(images[start : start + batch_size])).to(device)[:, None]
        b = x.shape[0]
        with torch.inference_mode():
            if mirror:
                both = _uv_map(net, torch.cat([x, torch.flip(x, dims=[3])], dim=0)).float()
                direct, mirrored = both[:b], both[b:]
                back = torch.flip(mirrored, dims=[4]).clone()
                back[:, :, 0] = -back[:, :, 0] + MIRROR_U_OFFSET
                uv = (direct + back) / 2
            else:
                uv = _uv_map(net, x).float()
            uv = torch.clamp((uv[:, 0] + 1) / 2, 0, 1).permute(0, 2, 3, 1)
        out[start : start + b] = uv.cpu().numpy()
    return out
