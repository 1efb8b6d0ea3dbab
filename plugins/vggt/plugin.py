"""geometry plugins ``vggt`` (depth branch, the default) and ``vggt-pointmap`` (point head).

Both run one forward pass of VGGT over all views at 518 px (long side) and return, at that
resolution: depth, depth_conf, points, extrinsic (OpenCV camera-from-world, world = view 0)
and intrinsic with pixel centres at +0.5 (VGGT's own principal point + 0.5).

- ``vggt``: points = the depth map unprojected with the predicted cameras (the paper's choice).
- ``vggt-pointmap``: points = the point head's world points (also writes ``points_conf``).

Importing this module is cheap: torch and the model code load inside ``run``.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from vggtface.device import DeviceName, pick_device
from vggtface.errors import UserError
from vggtface.geometry import unproject_depths
from vggtface.identity import file_sha256
from vggtface.plugin import Inputs, Params, Plugin, Result, WeightFile

from . import weights  # a module, not its names: tests patch weights.cached_hub_file / hub_reachable
from .config import PRESETS, resolve_config
from .preprocess import prepare_images
from .runtime import load_model, pick_precision, predict, to_project_intrinsics

_LICENCE = (
    "weights facebook/VGGT-1B (default): CC BY-NC 4.0, non-commercial use only; "
    "facebook/VGGT-1B-Commercial (hub_repo=facebook/VGGT-1B-Commercial): VGGT License, commercial use "
    "allowed except military uses (gated on the hub)"
)


class VGGTParams(Params):
    weights: str = Field(
        "hub", description="'hub' (Hugging Face cache, downloads on first use) or a local .safetensors/.pt file"
    )
    hub_repo: Literal["facebook/VGGT-1B", "facebook/VGGT-1B-Commercial"] = Field(
        "facebook/VGGT-1B",
        description="hub repository of the weights (the Commercial one has a licence for commercial use)",
    )
    revision: str = Field("", description="hub revision; empty = the pinned revision of hub_repo")
    filename: str = Field("model.safetensors", description="file in the hub repository (model.safetensors or model.pt)")
    preset: str = Field("vggt-1b", description="network sizes: 'vggt-1b' (released), 'tiny', or a config JSON file")
    dtype: Literal["auto", "float32", "bfloat16", "float16"] = Field(
        "auto", description="weights precision; auto = float32 weights, bf16/fp16 autocast on CUDA, float32 on CPU"
    )
    device: DeviceName = Field(
        "auto", description="torch device: auto (cuda, else mps, else cpu), cpu, cuda, cuda:1, mps"
    )
    image_size: int = Field(518, ge=14, description="long side of the network input in pixels (multiple of 14)")
    frames_chunk: int = Field(2, ge=1, description="frames per pass of the dense head (less memory when smaller)")

    @field_validator("image_size")
    @classmethod
    def _multiple_of_patch(cls, value: int) -> int:
        if value % 14:
            raise ValueError("must be a multiple of 14 (the patch size)")
        return value


def _config(params: VGGTParams):
    try:
        return resolve_config(params.preset)
    except KeyError:
        raise UserError(
            f"Parameter 'preset' is '{params.preset}': use one of {', '.join(PRESETS)} or the path of a config JSON "
            "file."
        ) from None
    except (ValueError, TypeError, OSError) as exc:
        raise UserError(f"VGGT config file {params.preset} is not usable ({exc}).") from exc


def _source(params: VGGTParams):
    if params.weights == "hub":
        return weights.hub_source(params.hub_repo, params.revision or None, params.filename)
    return weights.local_source(params.weights)


class VGGTGeometry(Plugin):
    """Cameras and depth from VGGT; points from the depth branch."""

    stage: ClassVar[str] = "geometry"
    name: ClassVar[str] = "vggt"
    version: ClassVar[str] = "1"
    Params: ClassVar[type[Params]] = VGGTParams
    summary: ClassVar[str] = "VGGT (own implementation): cameras + depth per view; points = depth unprojected"
    licence: ClassVar[str | None] = _LICENCE
    use_point_head: ClassVar[bool] = False

    def availability(self, params: VGGTParams) -> str | None:
        p = params
        for module, package in (
            ("torch", "torch"),
            ("safetensors", "safetensors"),
            ("huggingface_hub", "huggingface-hub"),
        ):
            if importlib.util.find_spec(module) is None:
                return f"the package {package} is missing: run `pip install {package}`"
        if p.weights != "hub":
            path = Path(p.weights).expanduser()
            return None if path.is_file() else f"weights file {path} not found: fix geometry.weights"
        try:
            _source(p)
        except UserError as exc:
            return str(exc)
        return None  # hub weights: the runner fetches them (or says why it cannot) through weights()

    def weights(self, params: VGGTParams) -> list[WeightFile]:
        """The hub checkpoint when ``weights='hub'`` (a local file is the user's, not declared)."""
        if params.weights != "hub":
            return []
        try:
            return [weights.weight_file(_source(params))]
        except UserError:  # an unknown repository: availability() names it
            return []

    def resources(self, params: VGGTParams) -> dict[str, str]:
        p = params
        res = {"weights": weights.source_identity(_source(p)), "preset": p.preset}
        if p.preset not in PRESETS:
            res["preset"] = f"config sha256:{file_sha256(Path(p.preset).expanduser())}"
        return res

    def run(self, inputs: Inputs, params: VGGTParams) -> Result:
        p = params
        images = np.asarray(inputs["frames"]["images"])  # u8 [V,S,S,3]: the frames contract holds
        cfg = _config(p)
        if self.use_point_head and cfg.point_head is None:
            raise UserError(f"Preset '{p.preset}' has no point head: use geometry=vggt.")
        device = pick_device(p.device)
        weights_dtype, autocast = pick_precision(p.dtype, device)
        source = _source(p)
        path = weights.resolve_file(source)
        identity = weights.source_identity(source)
        model = load_model(cfg, path, identity, device, weights_dtype, self.use_point_head)
        x = prepare_images(images, size=p.image_size, patch=cfg.patch_size)
        pred = predict(model, x, device, autocast_dtype=autocast, frames_chunk=p.frames_chunk)
        intrinsic = to_project_intrinsics(pred["intrinsic_vggt"])
        arrays = {
            "depth": pred["depth"],
            "depth_conf": pred["depth_conf"],
            "extrinsic": pred["extrinsic"],
            "intrinsic": intrinsic,
        }
        arrays = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in arrays.items()}
        if self.use_point_head:
            arrays["points"] = np.ascontiguousarray(pred["world_points"], dtype=np.float32)
            arrays["points_conf"] = np.ascontiguousarray(pred["world_points_conf"], dtype=np.float32)
        else:  # from the stored (float32) cameras, by the store's own rule: recomputed on read
            arrays["points"] = unproject_depths(arrays["depth"], arrays["intrinsic"], arrays["extrinsic"])
        h, w = pred["depth"].shape[1:]
        attrs = {
            "backbone": {
                "model": "VGGT",
                "preset": p.preset,
                "weights": identity,
                "licence": _LICENCE,
                "resolution": [int(h), int(w)],
                "device": device,
                "weights_dtype": str(weights_dtype).replace("torch.", ""),
                "autocast": None if autocast is None else str(autocast).replace("torch.", ""),
                "points_from": "point_head" if self.use_point_head else "depth",
                "pixel_centres": "+0.5 (VGGT principal point shifted by +0.5)",
            }
        }
        return Result(arrays=arrays, attrs=attrs, derived=() if self.use_point_head else ("points",))


class VGGTPointMapGeometry(VGGTGeometry):
    """Like ``vggt`` but the points come from VGGT's point head."""

    name: ClassVar[str] = "vggt-pointmap"
    summary: ClassVar[str] = "VGGT (own implementation): cameras + depth; points from the point head"
    use_point_head: ClassVar[bool] = True
