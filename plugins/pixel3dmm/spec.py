"""The sizes of a Pixel3DMM UV network, from its stored config and its state dict (no torch at import).

Which modules exist follows the config (``hyper_parameters['cfg']`` of the checkpoint): a
view embedding when ``n_views`` > 1, a grid position table when ``model.use_pos_enc``. Every
width and depth follows the weights when they are given (``net.``-prefixed names as in the
checkpoint): D = the backbone's ``pos_embed`` width, backbone depth = the number of
``blocks.*``, (n_views, Ve) from ``view_embed`` [1, n_views, Ve, 1, 1], E = the rows of
``vol_decoder.down_proj.weight``, head depth = the number of ``vol_decoder.layers.*``, 4P =
the rows of ``token_2_patch_content.weight``. Attention head counts are not in the weights:
the head uses ``model.num_heads``; the backbone uses :func:`backbone_heads`.

Only the RGB-to-UV path is supported; :func:`refusal` names the flag of any other configuration.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any, Mapping

from vggtface.errors import UserError

INPUT_SIZE = 512
"""Input side in pixels: the up-convolutions have fixed 64/128/256 outputs, so only 512 works."""
GRID = 32
"""DINO token grid side at 512 px (patch 16)."""
PATCH = 16
UPCONV_PATCH = 2
"""Output pixels per side that ``token_2_patch_content`` writes per position of the 256 x 256 map."""
PREFIX = "net."
"""Prefix of the network's names in a Lightning checkpoint's state dict."""
BACKBONE = "img_encoder.model."

NOT_ON_UV_PATH = (
    "dir_norm.", "dir_norm_uv.", "uv_enc_mlp.", "vol_decoder.norm.", "t_conv3_conf.", "token_2_patch_conf.",
)
"""Network names (after ``net.``) that the RGB-to-UV path never reads: the camera / UV-encoding
modulations, the head's final LayerNorm (built but never applied), the confidence branch."""
NOT_NETWORK = ("vertex_weight_mask",)
"""Checkpoint names outside the network (the training system's own buffers)."""

_CHANNELS = {"pos_map": 3, "normals": 3, "albedo": 3, "uv_map": 2, "depth": 1, "nocs": 3}
_DISENTANGLED = ("pos_map", "normals", "uv_map")


@dataclass(frozen=True)
class UVNetSpec:
    """Everything that sizes the network (see the module docstring for where each comes from)."""

    backbone: str
    """timm model name, e.g. ``vit_base_patch16_224.dino`` (built with pretrained=False)."""
    backbone_dim: int
    backbone_depth: int
    backbone_heads: int
    backbone_grid: int
    """Side of the backbone's stored position table (14 for the 224 px DINO models)."""
    n_views: int
    view_dim: int
    """Ve, the view-embedding channels (0 when n_views is 1)."""
    embed_dim: int
    num_layers: int
    num_heads: int
    prediction_dim: int
    """P, the channels the network predicts; the UV map is channels 0 and 1."""
    use_pos_enc: bool = False

    def backbone_overrides(self) -> dict[str, int]:
        """timm keyword overrides for sizes that differ from the named model's."""
        named = named_backbone(self.backbone)
        out = {}
        for key, ours, theirs in (("embed_dim", self.backbone_dim, named["embed_dim"]),
                                  ("depth", self.backbone_depth, named["depth"]),
                                  ("num_heads", self.backbone_heads, named["num_heads"])):
            if ours != theirs:
                out[key] = ours
        if self.backbone_grid * PATCH != named["img_size"]:
            out["img_size"] = self.backbone_grid * PATCH
        return out


def _get(cfg: Mapping, dotted: str, default: Any = None) -> Any:
    node: Any = cfg
    for key in dotted.split("."):
        if not isinstance(node, Mapping) or key not in node:
            return default
        node = node[key]
    return node


def prediction_types(cfg: Mapping) -> list[str]:
    value = _get(cfg, "model.prediction_type", [])
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",")]
    return [str(v) for v in value]


def refusal(cfg: Mapping) -> str | None:
    """Why the config is off the RGB-to-UV path (one sentence naming the flag), or None."""
    what = "the RGB-to-UV path of Pixel3DMM"
    checks = [
        ("model.feature_map_type", _get(cfg, "model.feature_map_type") == "DINO", "must be DINO"),
        ("model.use_uv_enc", not _get(cfg, "model.use_uv_enc", False), "must be false (it reads UV inputs)"),
        ("model.use_plucker", not _get(cfg, "model.use_plucker", False), "must be false (it reads camera rays)"),
        ("model.prior_input", not _get(cfg, "model.prior_input", False), "must be false (it reads prior predictions)"),
        ("model.n_facial_components", not _get(cfg, "model.n_facial_components", 0),
         "must be 0 (facial components replace the dense output)"),
        ("model.conv_dec", bool(_get(cfg, "model.conv_dec", False)), "must be true (the up-convolution decoder)"),
        ("model.prediction_type", "uv_map" in prediction_types(cfg), "must include uv_map"),
        ("model.prediction_type", "pos_map" not in prediction_types(cfg),
         "must not include pos_map (it would come before uv_map in the output channels)"),
        ("model.encoder_backbone", isinstance(_get(cfg, "model.encoder_backbone"), str), "must name a timm ViT"),
    ]
    for flag, ok, rule in checks:
        if not ok:
            return f"The checkpoint's config has {flag} = {_get(cfg, flag)!r}, which {rule} for {what}."
    return None


@lru_cache(maxsize=8)
def named_backbone(name: str) -> dict[str, int]:
    """embed_dim, depth, num_heads, img_size, patch and prefix tokens of timm's model ``name``
    (built on the meta device: no weights, no memory, no download)."""
    import timm
    import torch

    try:
        with torch.device("meta"):
            model = timm.create_model(name, pretrained=False, num_classes=0)
    except Exception as exc:
        raise UserError(f"The checkpoint's model.encoder_backbone '{name}' is not a timm model here ({exc}).") from None
    if not hasattr(model, "blocks") or not hasattr(model, "pos_embed"):
        raise UserError(f"The checkpoint's model.encoder_backbone '{name}' is not a ViT with a position table.")
    return {
        "embed_dim": int(model.embed_dim),
        "depth": len(model.blocks),
        "num_heads": int(model.blocks[0].attn.num_heads),
        "img_size": int(model.patch_embed.img_size[0]),
        "patch": int(model.patch_embed.patch_size[0]),
        "prefix_tokens": int(model.num_prefix_tokens),
    }


def backbone_heads(name: str, width: int) -> int:
    """Backbone attention heads for a ViT of ``width`` channels built from timm's ``name``.

    The rule: the named model's own head count when the width is its own; else width / 64 when
    64 divides it (the head width of every timm ViT-Ti/S/B/L); else width / 16 (the tiny test
    configuration recorded from the official code: width 48, 3 heads).
    """
    named = named_backbone(name)
    if width == named["embed_dim"]:
        return named["num_heads"]
    if width % 64 == 0:
        return width // 64
    if width % 16 == 0:
        return width // 16
    raise UserError(f"The backbone width {width} of the checkpoint is not a multiple of 16: no head count fits it.")


def _prediction_dim(cfg: Mapping) -> int:
    types = prediction_types(cfg)
    dis = bool(_get(cfg, "model.pred_disentangled", False))
    return sum(_CHANNELS.get(t, 0) * (2 if dis and t in _DISENTANGLED else 1) for t in types)


def spec_from_config(cfg: Mapping) -> UVNetSpec:
    """The sizes the config alone gives (the backbone's from its timm name)."""
    why = refusal(cfg)
    if why:
        raise UserError(why)
    name = str(_get(cfg, "model.encoder_backbone"))
    named = named_backbone(name)
    if named["patch"] != PATCH or named["prefix_tokens"] != 1:
        raise UserError(f"The backbone '{name}' must have 16 px patches and one class token (a DINO ViT).")
    n_views = int(_get(cfg, "n_views", 1))
    return UVNetSpec(
        backbone=name,
        backbone_dim=named["embed_dim"],
        backbone_depth=named["depth"],
        backbone_heads=named["num_heads"],
        backbone_grid=named["img_size"] // PATCH,
        n_views=n_views,
        view_dim=int(_get(cfg, "model.view_embed_dim", 0)) if n_views > 1 else 0,
        embed_dim=int(_get(cfg, "model.embedding_dim")),
        num_layers=int(_get(cfg, "model.num_layers")),
        num_heads=int(_get(cfg, "model.num_heads")),
        prediction_dim=_prediction_dim(cfg),
        use_pos_enc=bool(_get(cfg, "model.use_pos_enc", False)),
    )


def _count(names: list[str], prefix: str) -> int | None:
    found = {int(m.group(1)) for n in names if (m := re.match(re.escape(prefix) + r"(\d+)\.", n))}
    return max(found) + 1 if found else None


def spec_from_weights(cfg: Mapping, shapes: Mapping[str, tuple[int, ...]]) -> UVNetSpec:
    """The config's spec with every width and depth the weights hold (``net.``-prefixed names ->
    shapes). A size whose tensor is absent keeps the config's value; the strict load then names
    the missing tensor."""
    spec = spec_from_config(cfg)
    net = {k[len(PREFIX):]: tuple(v) for k, v in shapes.items() if k.startswith(PREFIX)}
    names = sorted(net)
    sizes: dict[str, Any] = {}
    pos = net.get(BACKBONE + "pos_embed")
    if pos is not None and len(pos) == 3:
        sizes["backbone_dim"] = pos[2]
        grid = math.isqrt(max(pos[1] - 1, 0))
        if grid * grid + 1 == pos[1]:
            sizes["backbone_grid"] = grid
    depth = _count(names, BACKBONE + "blocks.")
    if depth:
        sizes["backbone_depth"] = depth
    view = net.get("view_embed")
    if view is not None and len(view) == 5 and spec.n_views > 1:
        sizes["n_views"], sizes["view_dim"] = view[1], view[2]
    down = net.get("vol_decoder.down_proj.weight")
    if down is not None and len(down) == 2:
        sizes["embed_dim"] = down[0]
    layers = _count(names, "vol_decoder.layers.")
    if layers:
        sizes["num_layers"] = layers
    out = net.get("token_2_patch_content.weight")
    if out is not None and len(out) == 2 and out[0] % UPCONV_PATCH**2 == 0:
        sizes["prediction_dim"] = out[0] // UPCONV_PATCH**2
    spec = replace(spec, **sizes)
    if "backbone_dim" in sizes:
        spec = replace(spec, backbone_heads=backbone_heads(spec.backbone, spec.backbone_dim))
    if spec.embed_dim % spec.num_heads:
        raise UserError(
            f"The checkpoint's model.num_heads {spec.num_heads} does not divide its head width {spec.embed_dim}."
        )
    if spec.prediction_dim < 2:
        raise UserError(f"The checkpoint predicts {spec.prediction_dim} channel(s) per pixel; a UV map needs 2.")
    return spec
