"""DPT dense head (depth or point map + confidence) over four aggregator layers.

Each read layer's patch tokens are layer-normed, projected by a 1x1 convolution, offset by a
fixed sinusoidal embedding of the normalised pixel grid and brought to strides 4, 8, 16, 32
(of the patch grid: x4 up, x2 up, as is, x2 down). A RefineNet-style cascade fuses them
coarse-to-fine, the result is resized to the input resolution and a small convolutional
stack gives the prediction channels plus one confidence channel. Frames are processed in
chunks so that the full-resolution feature maps exist for a few frames at a time only.
"""

from __future__ import annotations

from typing import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from vggtface.progress import progress

from .config import DPTHeadConfig

_MAX_INTERP_ELEMENTS = 1_500_000_000


def _inv_log(y: torch.Tensor) -> torch.Tensor:
    return torch.sign(y) * torch.expm1(torch.abs(y))


_ACTIVATIONS = {
    "exp": torch.exp,
    "inv_log": _inv_log,
    "linear": lambda y: y,
    "relu": F.relu,
    "sigmoid": torch.sigmoid,
}
_CONF_ACTIVATIONS = {
    "expp1": lambda c: 1 + c.exp(),
    "expp0": torch.exp,
    "sigmoid": torch.sigmoid,
}


def _resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize with aligned corners, split over the batch when the result is huge."""
    if size[0] * size[1] * x.shape[0] * x.shape[1] <= _MAX_INTERP_ELEMENTS or x.shape[0] == 1:
        return F.interpolate(x, size=size, mode="bilinear", align_corners=True)
    parts = max(1, min(x.shape[0], size[0] * size[1] * x.shape[0] * x.shape[1] // _MAX_INTERP_ELEMENTS + 1))
    return torch.cat([F.interpolate(c, size=size, mode="bilinear", align_corners=True) for c in x.chunk(parts)])


def grid_embedding(
    channels: int, rows: int, cols: int, aspect: float, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """Sinusoidal embedding [channels, rows, cols] of a pixel grid spanning the image.

    Grid coordinates lie on a centred plane whose diagonal has length 2 (x span aspect/diag,
    y span 1/diag), sampled at cell centres; x fills the first half of the channels and y the
    second, each as [sin | cos] of position x 100^(-k / (channels/4)). Scaled by 0.1.
    """
    diag = (aspect**2 + 1.0) ** 0.5
    span_x, span_y = aspect / diag, 1.0 / diag
    xs = torch.linspace(-span_x * (cols - 1) / cols, span_x * (cols - 1) / cols, cols, dtype=dtype, device=device)
    ys = torch.linspace(-span_y * (rows - 1) / rows, span_y * (rows - 1) / rows, rows, dtype=dtype, device=device)
    quarter = channels // 4
    omega = 1.0 / 100.0 ** (torch.arange(quarter, dtype=torch.float64, device=device) / quarter)

    def sincos(values: torch.Tensor) -> torch.Tensor:
        angles = values.to(torch.float64)[:, None] * omega
        return torch.cat((angles.sin(), angles.cos()), dim=-1).float()

    ex = sincos(xs)[None, :, :].expand(rows, cols, 2 * quarter)
    ey = sincos(ys)[:, None, :].expand(rows, cols, 2 * quarter)
    emb = torch.cat((ex, ey), dim=-1) * 0.1
    return emb.permute(2, 0, 1).to(dtype)


class ResidualConvUnit(nn.Module):
    """relu(x) + conv2(relu(conv1(relu(x)))).

    Like the official unit, the input is rectified in place before the skip connection (so
    the skip adds relu(x)); callers pass temporaries only. In-place steps keep memory low.
    """

    def __init__(self, features: int):
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, 3, padding=1)
        self.conv2 = nn.Conv2d(features, features, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r = F.relu_(x)
        out = self.conv2(F.relu_(self.conv1(r)))
        return out.add_(r)


class FusionBlock(nn.Module):
    """Add the (refined) skip input, refine, upsample (to ``size`` or x2), 1x1 convolution."""

    def __init__(self, features: int, has_skip: bool = True):
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, 1)
        self.resConfUnit1 = ResidualConvUnit(features) if has_skip else None
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(
        self, x: torch.Tensor, skip: torch.Tensor | None = None, size: tuple[int, int] | None = None
    ) -> torch.Tensor:
        if self.resConfUnit1 is not None and skip is not None:
            x = self.resConfUnit1(skip).add_(x)
        x = self.resConfUnit2(x)
        if size is None:
            size = (x.shape[-2] * 2, x.shape[-1] * 2)
        return self.out_conv(_resize(x, size))


class DPTHead(nn.Module):
    """Tokens of the read layers -> (prediction [B,S,H,W,D-1], confidence [B,S,H,W])."""

    def __init__(self, cfg: DPTHeadConfig):
        super().__init__()
        self.cfg = cfg
        oc, feat = cfg.out_channels, cfg.features
        self.norm = nn.LayerNorm(cfg.dim_in)
        self.projects = nn.ModuleList(nn.Conv2d(cfg.dim_in, c, 1) for c in oc)
        self.resize_layers = nn.ModuleList(
            [
                nn.ConvTranspose2d(oc[0], oc[0], kernel_size=4, stride=4),
                nn.ConvTranspose2d(oc[1], oc[1], kernel_size=2, stride=2),
                nn.Identity(),
                nn.Conv2d(oc[3], oc[3], kernel_size=3, stride=2, padding=1),
            ]
        )
        scratch = nn.Module()
        for i, c in enumerate(oc, start=1):
            setattr(scratch, f"layer{i}_rn", nn.Conv2d(c, feat, 3, padding=1, bias=False))
        for i in range(1, 5):
            setattr(scratch, f"refinenet{i}", FusionBlock(feat, has_skip=i != 4))
        scratch.output_conv1 = nn.Conv2d(feat, feat // 2, 3, padding=1)
        scratch.output_conv2 = nn.Sequential(
            nn.Conv2d(feat // 2, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, cfg.output_dim, 1)
        )
        self.scratch = scratch
        self._activation = _ACTIVATIONS[cfg.activation]
        self._conf_activation = _CONF_ACTIVATIONS[cfg.conf_activation]

    @property
    def layers(self) -> tuple[int, ...]:
        return tuple(self.cfg.intermediate_layer_idx)

    def forward(
        self,
        tokens: Mapping[int, torch.Tensor],
        image_hw: tuple[int, int],
        patch_start_idx: int,
        frames_chunk: int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        first = tokens[self.layers[0]]
        s = first.shape[1]
        step = s if not frames_chunk or frames_chunk >= s else int(frames_chunk)
        preds, confs = [], []
        embeddings: dict[tuple, torch.Tensor] = {}  # the same grid embeddings for every chunk
        for start in progress(
            range(0, s, step),
            f"geometry: VGGT dense head (views, {step} per pass)",
            total=s,
            weight=lambda f0: min(s, f0 + step) - f0,
        ):
            p, c = self._forward_frames(tokens, image_hw, patch_start_idx, start, min(s, start + step), embeddings)
            preds.append(p)
            confs.append(c)
        if len(preds) == 1:
            return preds[0], confs[0]
        return torch.cat(preds, dim=1), torch.cat(confs, dim=1)

    def _forward_frames(
        self,
        tokens: Mapping[int, torch.Tensor],
        image_hw: tuple[int, int],
        start_idx: int,
        f0: int,
        f1: int,
        embeddings: dict[tuple, torch.Tensor],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        h, w = image_hw

        def add_embedding(x: torch.Tensor) -> torch.Tensor:
            key = tuple(x.shape[1:])
            if key not in embeddings:
                embeddings[key] = grid_embedding(x.shape[1], x.shape[2], x.shape[3], w / h, x.dtype, x.device)
            return x.add_(embeddings[key])

        rows, cols = h // self.cfg.patch_size, w // self.cfg.patch_size
        feats = []
        for i, layer in enumerate(self.layers):
            x = tokens[layer][:, f0:f1, start_idx:]
            b, s = x.shape[:2]
            x = self.norm(x.reshape(b * s, rows * cols, x.shape[-1]))
            x = x.permute(0, 2, 1).reshape(b * s, -1, rows, cols)
            x = self.projects[i](x)
            if self.cfg.pos_embed:
                x = add_embedding(x)
            feats.append(self.resize_layers[i](x))
            del x
        sc = self.scratch
        l1, l2, l3, l4 = (getattr(sc, f"layer{i + 1}_rn")(f) for i, f in enumerate(feats))
        del feats
        out = sc.refinenet4(l4, size=tuple(l3.shape[-2:]))
        del l4
        out = sc.refinenet3(out, l3, size=tuple(l2.shape[-2:]))
        del l3
        out = sc.refinenet2(out, l2, size=tuple(l1.shape[-2:]))
        del l2
        out = sc.refinenet1(out, l1)
        del l1
        out = sc.output_conv1(out)
        out = _resize(out, (rows * self.cfg.patch_size, cols * self.cfg.patch_size))
        if self.cfg.pos_embed:
            out = add_embedding(out)
        out = sc.output_conv2(out)
        out = out.permute(0, 2, 3, 1)
        pred = self._activation(out[..., :-1])
        conf = self._conf_activation(out[..., -1])
        return pred.reshape(b, s, *pred.shape[1:]), conf.reshape(b, s, *conf.shape[1:])
