"""Pixel3DMM's UV predictor as a torch module whose parameter names are the checkpoint's (minus ``net.``).

The path, for ``tar_rgb`` [B, N, 512, 512, 3] RGB in [0, 1] (B independent images; N views of
one sample that attend to each other; a single image is N = 1 and uses view slot 0):

1. Backbone (``img_encoder.model``, a timm DINO ViT): per channel (x - mean) / std with timm's
   mean/std for the named model (ImageNet's, RGB order); timm's ``forward_features`` (16 px
   patches -> 32 x 32 tokens, class token, the 14 x 14 position table resampled to 32 x 32 by
   antialiased bicubic interpolation on every call, pre-norm blocks with LayerNorm eps 1e-6,
   final norm); the class token dropped: [B*N, 1024, D], token t at row t // 32, column t % 32.
2. Grid [B, N, D, 32, 32]; plus ``patch_pos_enc`` [1, D, 32, 32] when the config has one;
   then, with n_views > 1, ``view_embed`` [1, n_views, Ve, 1, 1] slots 0..N-1 as Ve more
   channels after the D backbone channels.
3. Head (``vol_decoder``): ``down_proj`` Linear(D + Ve -> E) on channel-last features; then
   blocks over one sequence of N * 1024 tokens per image (order: view, row, column). A block:
   p = LN1(x); p = p + MHA1(p); p = p + MLP1(LN2(p)); p = LN3(p); p = p + MHA2(p);
   p = p + MLP2(LN4(p)) -- the residual stream restarts from the normalised tensor at LN1 and
   LN3. LayerNorm eps 1e-5; attention without any bias (packed q, k, v ``in_proj_weight``
   [3E, E], ``out_proj.weight``), scaled dot product; MLPs E -> 4E -> E with exact GELU. The
   head's final ``norm`` exists in checkpoints but is never applied (not built here).
4. ``t_conv1..3``: ConvTranspose2d(E, E, 2, stride 2) each followed by exact GELU: 64, 128, 256 px.
5. ``token_2_patch_content`` Linear(E -> 4P) at each of the 256 x 256 positions; output pixel
   (2i + a, 2j + b), channel c is feature (2a + b) P + c at position (i, j): [B, N, P, 512, 512].
   The UV map is channels 0 (u) and 1 (v), in about [-1, 1], with no output activation.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .spec import GRID, INPUT_SIZE, UPCONV_PATCH, UVNetSpec

HEAD_LN_EPS = 1e-5


class BiasFreeSelfAttention(nn.Module):
    """Multi-head self-attention with ``nn.MultiheadAttention``'s parameter names and no biases."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.out_proj = nn.Linear(dim, dim, bias=False)
        nn.init.xavier_uniform_(self.in_proj_weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, dim = x.shape
        qkv = F.linear(x, self.in_proj_weight).view(b, n, 3, self.heads, dim // self.heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each [b, heads, n, head_dim]
        y = F.scaled_dot_product_attention(q, k, v)
        return self.out_proj(y.transpose(1, 2).reshape(b, n, dim))


def _mlp(dim: int) -> nn.Sequential:
    """E -> 4E -> E with exact GELU; the Identity keeps the checkpoint's indices (0 and 3)."""
    return nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Identity(), nn.Linear(4 * dim, dim))


class HeadBlock(nn.Module):
    """One head block (step 3 of the module docstring)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=HEAD_LN_EPS)
        self.self_attn = BiasFreeSelfAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=HEAD_LN_EPS)
        self.mlp = _mlp(dim)
        self.norm3 = nn.LayerNorm(dim, eps=HEAD_LN_EPS)
        self.self_attn2 = BiasFreeSelfAttention(dim, heads)
        self.norm4 = nn.LayerNorm(dim, eps=HEAD_LN_EPS)
        self.mlp2 = _mlp(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.norm1(x)
        p = p + self.self_attn(p)
        p = p + self.mlp(self.norm2(p))
        p = self.norm3(p)
        p = p + self.self_attn2(p)
        return p + self.mlp2(self.norm4(p))


class Head(nn.Module):
    """``vol_decoder``: the down-projection and the blocks (no final norm: it is never applied)."""

    def __init__(self, in_dim: int, dim: int, layers: int, heads: int):
        super().__init__()
        self.down_proj = nn.Linear(in_dim, dim)
        self.layers = nn.ModuleList(HeadBlock(dim, heads) for _ in range(layers))


class Backbone(nn.Module):
    """``img_encoder``: the timm ViT as ``.model`` and its input normalisation (not weights)."""

    def __init__(self, spec: UVNetSpec):
        super().__init__()
        import timm

        self.model = timm.create_model(
            spec.backbone, pretrained=False, dynamic_img_size=True, num_classes=0, **spec.backbone_overrides()
        )
        config = timm.data.resolve_model_data_config(self.model)
        self.mean = tuple(float(m) for m in config["mean"])
        self.std = tuple(float(s) for s in config["std"])

    def normalise(self, rgb: torch.Tensor) -> torch.Tensor:
        """[M, 3, H, W] RGB in [0, 1] -> the backbone's input."""
        mean = torch.tensor(self.mean, device=rgb.device, dtype=rgb.dtype).view(1, 3, 1, 1)
        std = torch.tensor(self.std, device=rgb.device, dtype=rgb.dtype).view(1, 3, 1, 1)
        return (rgb - mean) / std

    def position_table(self, grid: int = GRID) -> torch.Tensor:
        """The position table as the forward pass adds it at ``grid`` x ``grid`` tokens [1, 1 + grid^2, D]."""
        from timm.layers import resample_abs_pos_embed

        return resample_abs_pos_embed(self.model.pos_embed, new_size=(grid, grid),
                                      old_size=self.model.patch_embed.grid_size, num_prefix_tokens=1)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        """[M, 3, 512, 512] RGB in [0, 1] -> tokens [M, 1024, D] (class token dropped)."""
        return self.model.forward_features(self.normalise(rgb))[:, 1:]


class Pixel3DMMUVNet(nn.Module):
    """The UV predictor (module docstring); ``state_dict()`` names = checkpoint names minus ``net.``."""

    def __init__(self, spec: UVNetSpec):
        super().__init__()
        self.spec = spec
        e = spec.embed_dim
        self.img_encoder = Backbone(spec)
        if spec.use_pos_enc:
            self.patch_pos_enc = nn.Parameter(torch.zeros(1, spec.backbone_dim, GRID, GRID))
        if spec.n_views > 1:
            self.view_embed = nn.Parameter(torch.zeros(1, spec.n_views, spec.view_dim, 1, 1))
        self.vol_decoder = Head(spec.backbone_dim + spec.view_dim, e, spec.num_layers, spec.num_heads)
        self.t_conv1 = nn.ConvTranspose2d(e, e, 2, stride=2)
        self.t_conv2 = nn.ConvTranspose2d(e, e, 2, stride=2)
        self.t_conv3 = nn.ConvTranspose2d(e, e, 2, stride=2)
        self.token_2_patch_content = nn.Linear(e, UPCONV_PATCH**2 * spec.prediction_dim)

    def _check_input(self, tar_rgb: torch.Tensor) -> tuple[int, int]:
        if tar_rgb.ndim != 5 or tuple(tar_rgb.shape[2:]) != (INPUT_SIZE, INPUT_SIZE, 3):
            raise ValueError(f"Pixel3DMM takes tar_rgb [B,N,512,512,3], got {list(tar_rgb.shape)}")
        b, n = tar_rgb.shape[:2]
        if n > max(self.spec.n_views, 1):
            raise ValueError(f"this network has {self.spec.n_views} view slot(s), got N = {n} views per sample")
        return b, n

    def forward(self, tar_rgb: torch.Tensor, trace: dict[str, Any] | None = None) -> torch.Tensor:
        """UV map [B, N, 2, 512, 512] for ``tar_rgb`` [B, N, 512, 512, 3]; ``trace``, when given,
        receives the intermediates (names as in the reference recording)."""

        def note(name: str, value: torch.Tensor) -> None:
            if trace is not None:
                trace[name] = value

        b, n = self._check_input(tar_rgb)
        images = tar_rgb.reshape(b * n, INPUT_SIZE, INPUT_SIZE, 3).permute(0, 3, 1, 2)
        with torch.no_grad():  # the backbone is frozen on this path
            tokens = self.img_encoder(images)
        if trace is not None:
            note("pos_embed_resampled", self.img_encoder.position_table())
        note("dino_tokens", tokens)
        grid = tokens.transpose(1, 2).reshape(b * n, -1, GRID, GRID)
        if self.spec.use_pos_enc:
            grid = grid + self.patch_pos_enc
        grid = grid.reshape(b, n, -1, GRID, GRID)
        if self.spec.n_views > 1:
            slots = self.view_embed[:, :n].to(grid.dtype).expand(b, n, -1, GRID, GRID)
            grid = torch.cat([grid, slots], dim=2)
        note("transformer_in", grid)
        x = self.vol_decoder.down_proj(grid.permute(0, 1, 3, 4, 2))  # [B, N, 32, 32, E]
        note("down_proj_out", x)
        e = x.shape[-1]
        x = x.reshape(b, n * GRID * GRID, e)
        for i, block in enumerate(self.vol_decoder.layers):
            x = block(x)
            note(f"transformer_layer{i}_out", x.view(b, n, GRID, GRID, e).permute(0, 1, 4, 2, 3))
        x = x.view(b * n, GRID, GRID, e).permute(0, 3, 1, 2)
        for i, conv in enumerate((self.t_conv1, self.t_conv2, self.t_conv3), start=1):
            x = conv(x)
            note(f"t_conv{i}_out_pre_gelu", x)
            x = F.gelu(x)
        out = self.token_2_patch_content(x.permute(0, 2, 3, 1))  # [B*N, 256, 256, 4P]
        side, p = out.shape[1], self.spec.prediction_dim
        out = out.reshape(b * n, side, side, UPCONV_PATCH, UPCONV_PATCH, p).permute(0, 5, 1, 3, 2, 4)
        uv = out.reshape(b, n, p, side * UPCONV_PATCH, side * UPCONV_PATCH)[:, :, :2]
        note("uv_map", uv)
        return uv
