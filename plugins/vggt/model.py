"""The VGGT network as built here: aggregator, camera head, depth head, optional point head.

The track head is never built. Submodule names equal the official ones (``aggregator``,
``camera_head``, ``depth_head``, ``point_head``), so a checkpoint's keys map one to one.
"""

from __future__ import annotations

from contextlib import nullcontext
from typing import Any

import torch
from torch import nn

from .aggregator import Aggregator
from .camera_head import CameraHead, decode_pose
from .config import VGGTConfig
from .dpt_head import DPTHead


class VGGT(nn.Module):
    """images [B,S,3,H,W] RGB in [0,1] (H, W multiples of the patch size) -> predictions."""

    def __init__(self, cfg: VGGTConfig, point_head: bool = False):
        super().__init__()
        cfg.validate()
        if point_head and cfg.point_head is None:
            raise ValueError("this configuration has no point head")
        self.cfg = cfg
        self.aggregator = Aggregator(cfg.aggregator, cfg.dino, cfg.patch_size)
        self.camera_head = CameraHead(cfg.camera_head)
        self.depth_head = DPTHead(cfg.depth_head)
        self.point_head = DPTHead(cfg.point_head) if point_head else None

    def kept_layers(self, keep_all: bool = False) -> tuple[int, ...]:
        """Aggregator layers held in memory: those the built heads read (or all of them)."""
        if keep_all:
            return tuple(range(self.cfg.aggregator.depth))
        return self.cfg.needed_layers(point_head=self.point_head is not None)

    def forward(
        self,
        images: torch.Tensor,
        *,
        keep_all: bool = False,
        frames_chunk: int | None = 2,
        autocast_dtype: torch.dtype | None = None,
        return_tokens: bool = False,
        all_poses: bool = False,
    ) -> dict[str, Any]:
        """Predictions: ``pose_enc`` [B,S,9] (last iteration; all of them as ``pose_enc_list``
        when ``all_poses``), ``extrinsic`` [B,S,3,4], ``intrinsic`` [B,S,3,3] (VGGT convention,
        integer pixel centres), ``depth`` [B,S,H,W,1], ``depth_conf`` [B,S,H,W] and, with a point
        head, ``world_points`` [B,S,H,W,3] and ``world_points_conf``.

        ``autocast_dtype`` runs the aggregator under CUDA/MPS autocast; the heads then run in
        the weights' dtype on float tokens, as the official model does.
        """
        if images.ndim == 4:
            images = images[None]
        h, w = images.shape[-2:]
        p = self.cfg.patch_size
        if h % p or w % p:
            raise ValueError(f"image size {h}x{w} is not a multiple of the patch size {p}")
        weight_dtype = self.aggregator.camera_token.dtype
        images = images.to(weight_dtype)
        ctx = (
            torch.autocast(device_type=images.device.type, dtype=autocast_dtype)
            if autocast_dtype is not None
            else nullcontext()
        )
        with ctx:
            tokens = self.aggregator(images, keep=self.kept_layers(keep_all))
        tokens = {k: v.to(weight_dtype) for k, v in tokens.items()}
        start = self.aggregator.patch_start_idx
        out: dict[str, Any] = {}
        poses = self.camera_head(tokens[self.cfg.aggregator.depth - 1])
        out["pose_enc"] = poses[-1]
        if all_poses:
            out["pose_enc_list"] = poses
        out["extrinsic"], out["intrinsic"] = decode_pose(poses[-1].float(), h, w)
        out["depth"], out["depth_conf"] = self.depth_head(tokens, (h, w), start, frames_chunk)
        if self.point_head is not None:
            out["world_points"], out["world_points_conf"] = self.point_head(tokens, (h, w), start, frames_chunk)
        if return_tokens:
            out["tokens"] = tokens
        return out


def build_model(cfg: VGGTConfig, point_head: bool = False, device: str | torch.device = "meta") -> VGGT:
    """Construct the network with uninitialised parameters on ``device`` (meta by default:
    no memory until weights are assigned)."""
    with torch.device(device):
        return VGGT(cfg, point_head=point_head)


def init_random_(
    model: VGGT, seed: int = 0, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32
) -> VGGT:
    """Materialise a meta-built model with random weights (for benchmarks): N(0, 0.02) for
    weights, zero biases, ones for norm weights, LayerScale at 0.01."""
    model = model.to(dtype).to_empty(device=device)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    with torch.no_grad():
        for name, prm in model.named_parameters():
            leaf = name.rsplit(".", 1)[-1]
            if leaf == "bias":
                prm.zero_()
            elif leaf == "gamma":
                prm.fill_(0.01)
            elif prm.ndim == 1:
                prm.fill_(1.0)
            else:
                prm.copy_(torch.randn(prm.shape, generator=gen, dtype=torch.float32).mul_(0.02).to(dtype))
    return model.eval()
