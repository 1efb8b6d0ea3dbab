"""DINOv2 ViT with register tokens, used as VGGT's per-frame patch embedding.

Token order inside the ViT: [cls, registers..., patches...]; the learned positional embedding
covers cls + a square grid of (img_size / patch)^2 patches and is resized bicubically when
the input grid differs. Only the normalised patch tokens leave the module.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import DinoConfig
from .layers import Block


class _PatchProjection(nn.Module):
    """Non-overlapping patch convolution; the wrapper keeps the checkpoint name ``patch_embed.proj``."""

    def __init__(self, patch: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch, stride=patch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class DinoViT(nn.Module):
    """Images [N,3,H,W] (normalised, H and W multiples of the patch) -> patch tokens [N, h*w, C]."""

    def __init__(self, cfg: DinoConfig):
        super().__init__()
        self.cfg = cfg
        dim = cfg.embed_dim
        grid = cfg.img_size // cfg.patch_size
        self.patch_embed = _PatchProjection(cfg.patch_size, dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, grid * grid + 1, dim))
        self.register_tokens = (
            nn.Parameter(torch.zeros(1, cfg.num_register_tokens, dim)) if cfg.num_register_tokens else None
        )
        # Unused at inference; kept so that the official checkpoints load strictly.
        self.mask_token = nn.Parameter(torch.zeros(1, dim))
        self.blocks = nn.ModuleList(
            Block(dim, cfg.num_heads, cfg.mlp_ratio, init_values=cfg.init_values or None, norm_eps=1e-6)
            for _ in range(cfg.depth)
        )
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def positional_embedding(self, rows: int, cols: int) -> torch.Tensor:
        """Positional embedding [1, 1 + rows*cols, C] for a rows x cols patch grid."""
        pos = self.pos_embed
        n = pos.shape[1] - 1
        if rows * cols == n and rows == cols:
            return pos
        side = int(math.sqrt(n))
        dim = pos.shape[-1]
        grid = pos[:, 1:].float().reshape(1, side, side, dim).permute(0, 3, 1, 2)
        if self.cfg.interpolate_offset:
            scale = ((rows + self.cfg.interpolate_offset) / side, (cols + self.cfg.interpolate_offset) / side)
            grid = F.interpolate(grid, scale_factor=scale, mode="bicubic", antialias=self.cfg.interpolate_antialias)
        else:
            grid = F.interpolate(grid, size=(rows, cols), mode="bicubic", antialias=self.cfg.interpolate_antialias)
        grid = grid.permute(0, 2, 3, 1).reshape(1, rows * cols, dim)
        return torch.cat((pos[:, :1].float(), grid), dim=1).to(pos.dtype)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        n, _, h, w = images.shape
        rows, cols = h // self.cfg.patch_size, w // self.cfg.patch_size
        x = self.patch_embed(images)
        x = torch.cat((self.cls_token.expand(n, -1, -1), x), dim=1)
        x = x + self.positional_embedding(rows, cols)
        if self.register_tokens is not None:
            x = torch.cat((x[:, :1], self.register_tokens.expand(n, -1, -1), x[:, 1:]), dim=1)
        for block in self.blocks:
            x = block(x)
        return self.norm(x)[:, 1 + self.cfg.num_register_tokens :]
