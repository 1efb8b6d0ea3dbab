"""Camera head and the absT_quaR_FoV pose encoding.

The head reads the camera token of every frame from the last aggregator layer and refines a
9-vector per frame over a few iterations: translation t (3), quaternion (x, y, z, w) of the
camera-from-world rotation (4), vertical and horizontal field of view in radians (2). Each
iteration embeds the current estimate, modulates the (fixed) normalised camera tokens with it
(adaLN: shift, scale, gate), runs the trunk (attention across frames) and adds a delta.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import CameraHeadConfig
from .layers import Block, Mlp

POSE_DIM = 9


class CameraHead(nn.Module):
    """Aggregator tokens [B,S,P,2C] of the last layer -> list of pose encodings [B,S,9]."""

    def __init__(self, cfg: CameraHeadConfig):
        super().__init__()
        self.cfg = cfg
        dim = cfg.dim_in
        self.trunk = nn.Sequential(
            *(
                Block(dim, cfg.num_heads, cfg.mlp_ratio, init_values=cfg.init_values or None)
                for _ in range(cfg.trunk_depth)
            )
        )
        self.token_norm = nn.LayerNorm(dim)
        self.trunk_norm = nn.LayerNorm(dim)
        self.empty_pose_tokens = nn.Parameter(torch.zeros(1, 1, POSE_DIM))
        self.embed_pose = nn.Linear(POSE_DIM, dim)
        # Index 0 is the (parameter-free) SiLU, as in the checkpoint's ``poseLN_modulation.1``.
        self.poseLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 3 * dim))
        self.pose_branch = Mlp(dim, dim // 2, POSE_DIM)

    def forward(self, last_tokens: torch.Tensor, iterations: int | None = None) -> list[torch.Tensor]:
        n_iter = self.cfg.num_iterations if iterations is None else iterations
        tokens = self.token_norm(last_tokens[:, :, 0])
        b, s, _ = tokens.shape
        normed = F.layer_norm(tokens, tokens.shape[-1:], eps=1e-6)
        raw = None
        encodings = []
        for _ in range(n_iter):
            source = self.empty_pose_tokens.expand(b, s, -1) if raw is None else raw
            shift, scale, gate = self.poseLN_modulation(self.embed_pose(source)).chunk(3, dim=-1)
            x = gate * (normed * (1 + scale) + shift) + tokens
            delta = self.pose_branch(self.trunk_norm(self.trunk(x)))
            raw = delta if raw is None else raw + delta
            # translation and quaternion stay linear; the fields of view pass a ReLU
            encodings.append(torch.cat((raw[..., :7], F.relu(raw[..., 7:])), dim=-1))
        return encodings


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [...,3,3] of quaternions [...,4] in (x, y, z, w) order (any norm)."""
    x, y, z, w = q.unbind(-1)
    two_s = 2.0 / (q * q).sum(-1)
    rows = (
        1 - two_s * (y * y + z * z), two_s * (x * y - z * w), two_s * (x * z + y * w),
        two_s * (x * y + z * w), 1 - two_s * (x * x + z * z), two_s * (y * z - x * w),
        two_s * (x * z - y * w), two_s * (y * z + x * w), 1 - two_s * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def decode_pose(encoding: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """absT_quaR_FoV [...,9] -> (extrinsic [...,3,4] OpenCV camera-from-world, intrinsic [...,3,3]).

    The intrinsics follow VGGT's own convention: pixel centres at integer coordinates and the
    principal point at (W/2, H/2). Add 0.5 to the principal point for the +0.5 convention.
    """
    t = encoding[..., :3]
    rot = quaternion_to_matrix(encoding[..., 3:7])
    extrinsic = torch.cat((rot, t[..., None]), dim=-1)
    fy = (height / 2.0) / torch.tan(encoding[..., 7] / 2.0)
    fx = (width / 2.0) / torch.tan(encoding[..., 8] / 2.0)
    intrinsic = torch.zeros(encoding.shape[:-1] + (3, 3), dtype=encoding.dtype, device=encoding.device)
    intrinsic[..., 0, 0] = fx
    intrinsic[..., 1, 1] = fy
    intrinsic[..., 0, 2] = width / 2.0
    intrinsic[..., 1, 2] = height / 2.0
    intrinsic[..., 2, 2] = 1.0
    return extrinsic, intrinsic
