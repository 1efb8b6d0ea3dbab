"""Sizes of the VGGT network as plain dataclasses (no torch import here).

The released model (facebook/VGGT-1B) is the ``vggt-1b`` preset. Other sizes can be read from
a JSON file in the format of the recorded reference configuration (``dino``, ``aggregator``,
``camera_head``, ``depth_head`` and an optional ``point_head`` section), so a tiny network
for tests is described by data rather than code.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping


@dataclass(frozen=True)
class DinoConfig:
    """DINOv2 ViT patch embedding (with register tokens) that turns each frame into tokens."""

    img_size: int = 518
    """Training image size in pixels; ``pos_embed`` holds (img_size / patch_size)^2 + 1 rows."""
    patch_size: int = 14
    embed_dim: int = 1024
    depth: int = 24
    num_heads: int = 16
    mlp_ratio: float = 4.0
    num_register_tokens: int = 4
    interpolate_antialias: bool = True
    interpolate_offset: float = 0.0
    init_values: float = 1.0
    """LayerScale initial value; 0 means the blocks have no LayerScale parameters."""


@dataclass(frozen=True)
class AggregatorConfig:
    """Alternating frame/global attention over the tokens of all frames."""

    embed_dim: int = 1024
    depth: int = 24
    num_heads: int = 16
    mlp_ratio: float = 4.0
    num_register_tokens: int = 4
    qkv_bias: bool = True
    proj_bias: bool = True
    ffn_bias: bool = True
    aa_order: tuple[str, ...] = ("frame", "global")
    aa_block_size: int = 1
    qk_norm: bool = True
    rope_freq: float = 100.0
    """Base frequency of the 2D rotary embedding; <= 0 disables it."""
    init_values: float = 0.01


@dataclass(frozen=True)
class CameraHeadConfig:
    """Camera head: a transformer trunk over the camera tokens, refined iteratively."""

    dim_in: int = 2048
    trunk_depth: int = 4
    num_heads: int = 16
    mlp_ratio: float = 4.0
    init_values: float = 0.01
    num_iterations: int = 4
    pose_encoding_type: str = "absT_quaR_FoV"


@dataclass(frozen=True)
class DPTHeadConfig:
    """DPT dense head reading four aggregator layers."""

    dim_in: int = 2048
    patch_size: int = 14
    output_dim: int = 2
    activation: str = "exp"
    conf_activation: str = "expp1"
    features: int = 256
    out_channels: tuple[int, ...] = (256, 512, 1024, 1024)
    intermediate_layer_idx: tuple[int, ...] = (4, 11, 17, 23)
    pos_embed: bool = True


@dataclass(frozen=True)
class VGGTConfig:
    """The whole network. ``point_head`` is None when the preset has no point head."""

    patch_size: int = 14
    dino: DinoConfig = field(default_factory=DinoConfig)
    aggregator: AggregatorConfig = field(default_factory=AggregatorConfig)
    camera_head: CameraHeadConfig = field(default_factory=CameraHeadConfig)
    depth_head: DPTHeadConfig = field(default_factory=DPTHeadConfig)
    point_head: DPTHeadConfig | None = field(
        default_factory=lambda: DPTHeadConfig(output_dim=4, activation="inv_log")
    )

    @property
    def patch_start_idx(self) -> int:
        """Index of the first patch token (after one camera token and the register tokens)."""
        return 1 + self.aggregator.num_register_tokens

    def needed_layers(self, point_head: bool = False) -> tuple[int, ...]:
        """Aggregator layers (0-based) that the built heads read: DPT layers and the last one."""
        layers = set(self.depth_head.intermediate_layer_idx) | {self.aggregator.depth - 1}
        if point_head and self.point_head is not None:
            layers |= set(self.point_head.intermediate_layer_idx)
        return tuple(sorted(layers))

    def validate(self) -> "VGGTConfig":
        """Raise ValueError when the sizes cannot form a network; return self."""
        d, a = self.dino, self.aggregator
        problems = []
        if d.embed_dim != a.embed_dim:
            problems.append(f"dino.embed_dim {d.embed_dim} != aggregator.embed_dim {a.embed_dim}")
        if d.patch_size != self.patch_size:
            problems.append(f"dino.patch_size {d.patch_size} != patch_size {self.patch_size}")
        if d.num_register_tokens != a.num_register_tokens:
            problems.append("dino and aggregator register token counts differ")
        if a.depth % a.aa_block_size:
            problems.append(f"aggregator.depth {a.depth} is not a multiple of aa_block_size {a.aa_block_size}")
        if sorted(a.aa_order) != ["frame", "global"]:
            problems.append(f"aggregator.aa_order must hold 'frame' and 'global' once each, got {list(a.aa_order)}")
        head_dim = a.embed_dim // a.num_heads
        if a.embed_dim % a.num_heads or (a.rope_freq > 0 and head_dim % 4):
            problems.append(f"aggregator head size {a.embed_dim}/{a.num_heads} must be an integer divisible by 4")
        if self.camera_head.pose_encoding_type != "absT_quaR_FoV":
            problems.append(f"unsupported pose encoding {self.camera_head.pose_encoding_type!r}")
        for name, head in (("depth_head", self.depth_head), ("point_head", self.point_head)):
            if head is None:
                continue
            if head.dim_in != 2 * a.embed_dim:
                problems.append(f"{name}.dim_in {head.dim_in} != 2 * aggregator.embed_dim")
            if len(head.out_channels) != 4 or len(head.intermediate_layer_idx) != 4:
                problems.append(f"{name} needs 4 out_channels and 4 intermediate layers")
            if any(not 0 <= i < a.depth for i in head.intermediate_layer_idx):
                problems.append(f"{name}.intermediate_layer_idx {list(head.intermediate_layer_idx)} outside "
                    f"0..{a.depth - 1}")
        if self.camera_head.dim_in != 2 * a.embed_dim:
            problems.append("camera_head.dim_in != 2 * aggregator.embed_dim")
        if problems:
            raise ValueError("invalid VGGT configuration: " + "; ".join(problems))
        return self

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _section(cls: type, data: Mapping[str, Any] | None, where: str) -> Any:
    """Build one config dataclass from a JSON section, ignoring informational keys."""
    if data is None:
        return None
    known = {f.name for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            continue
        if isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    if where == "dino" and int(data.get("block_chunks", 0) or 0) > 0:
        raise ValueError("dino.block_chunks > 0 (chunked block names) is not supported")
    return cls(**kwargs)


def config_from_dict(data: Mapping[str, Any]) -> VGGTConfig:
    """A config from a mapping in the reference JSON format (see module docstring)."""
    patch = int(data.get("patch_size", data.get("dino", {}).get("patch_size", 14)))
    cfg = VGGTConfig(
        patch_size=patch,
        dino=_section(DinoConfig, data["dino"], "dino"),
        aggregator=_section(AggregatorConfig, data["aggregator"], "aggregator"),
        camera_head=_section(CameraHeadConfig, data["camera_head"], "camera_head"),
        depth_head=_section(DPTHeadConfig, data["depth_head"], "depth_head"),
        point_head=_section(DPTHeadConfig, data.get("point_head"), "point_head"),
    )
    declared = data.get("patch_start_idx")
    if declared is not None and int(declared) != cfg.patch_start_idx:
        raise ValueError(f"patch_start_idx {declared} does not match 1 + register tokens = {cfg.patch_start_idx}")
    return cfg.validate()


def load_config(path: str | Path) -> VGGTConfig:
    """Read a config JSON file in the reference format."""
    with open(path, encoding="utf-8") as fh:
        return config_from_dict(json.load(fh))


def _small(depth: int = 2, dim: int = 32, heads: int = 2) -> VGGTConfig:
    dpt = DPTHeadConfig(
        dim_in=2 * dim, features=16, out_channels=(8, 16, 32, 32), intermediate_layer_idx=(0, 1, 2, depth - 1)
    )
    return VGGTConfig(
        dino=DinoConfig(img_size=56, embed_dim=dim, depth=2, num_heads=heads),
        aggregator=AggregatorConfig(embed_dim=dim, depth=depth, num_heads=heads),
        camera_head=CameraHeadConfig(dim_in=2 * dim, trunk_depth=1, num_heads=heads),
        depth_head=dpt,
        point_head=replace(dpt, output_dim=4, activation="inv_log"),
    ).validate()


PRESETS: dict[str, VGGTConfig] = {
    "vggt-1b": VGGTConfig().validate(),
    "tiny": _small(depth=4),
}
"""Named sizes: the released 1B model and a tiny network for tests and quick benchmarks."""


def resolve_config(preset: str) -> VGGTConfig:
    """A preset name or the path of a config JSON file."""
    if preset in PRESETS:
        return PRESETS[preset]
    path = Path(preset).expanduser()
    if path.suffix.lower() == ".json" and path.is_file():
        return load_config(path)
    raise KeyError(preset)
