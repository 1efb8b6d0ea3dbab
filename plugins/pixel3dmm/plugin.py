"""``uv=pixel3dmm`` (default): per-pixel template UV from Pixel3DMM's UV network (our implementation,
:mod:`.network`, reading the official ``uv.ckpt``), plus a face mask.

Input: the frames stage's square crops, as float RGB in [0, 1] resized to 512 x 512; output:
the mirror-ensembled UV map [V, 512, 512, 2] in [0, 1] (:mod:`.ensemble`) and the mask.
"""

from __future__ import annotations

import importlib.util
from typing import ClassVar, Literal

from pydantic import Field

from vggtface.device import DeviceName, pick_device
from vggtface.errors import UserError
from vggtface.identity import quick_identity
from vggtface.model_cache import cached_model
from vggtface.plugin import Inputs, Plugin, Result, WeightFile
from vggtface.masks.choose import make_masks, mask_availability, mask_notice, mask_resources, mask_weights
from vggtface.masks.params import MaskParams

from .checkpoint import convert_to_safetensors
from .ensemble import predict_uv
from .loader import availability, build_network, cache_checkpoint, checkpoint_path, load_network
from .preprocess import INPUT_SIZE, network_input
from .weights import weight_file

LICENCE = (
    "Pixel3DMM uv.ckpt: CC BY-NC 4.0 (non-commercial; github.com/SimonGiebenhain/pixel3dmm); "
    "mask=facer adds pyfacer's models: RetinaFace weights MIT, FaRL celebm parser trained on CelebAMask-HQ "
    "(non-commercial research and education only)"
)


class Pixel3DMMParams(MaskParams):
    checkpoint: str = Field(
        default="",
        description="uv.ckpt or a converted .safetensors; empty: $PIXEL3DMM_UV_CKPT, else "
        "$PIXEL3DMM_CODE_BASE/pretrained_weights/uv.ckpt, else the user cache (vggtface models download)",
    )
    device: DeviceName = Field(
        default="auto", description="torch device: auto (cuda, else mps, else cpu), cpu, cuda, cuda:1, mps"
    )
    precision: Literal["float32", "bfloat16", "float16"] = Field(
        default="float32",
        description="network arithmetic: float32, or bfloat16/float16 autocast (CUDA; bfloat16 also on CPU)",
    )
    batch_size: int = Field(
        default=4, ge=1, description="views per network call (each call also runs their mirror images)"
    )
    mirror_ensemble: bool = Field(
        default=True, description="average with the prediction on the mirrored image (the official inference)"
    )
    trust_checkpoint: bool = Field(
        default=False,
        description="read a .ckpt with full unpickling (may run code from the file); default: an allow-list "
        "of plain types",
    )


class Pixel3DMMUV(Plugin):
    """Pixel3DMM UV maps (512 x 512, mirror ensemble, [0,1]) of the square crops, and a soft face mask."""

    stage: ClassVar[str] = "uv"
    name: ClassVar[str] = "pixel3dmm"
    version: ClassVar[str] = "3"
    Params = Pixel3DMMParams
    summary: ClassVar[str] = "Pixel3DMM UV predictor (our network, the official uv.ckpt) with a face-parser mask"
    licence: ClassVar[str | None] = LICENCE

    @classmethod
    def convert_checkpoint(cls, src: str, out: str, trust: bool = False) -> dict:
        """Write ``src``'s weights and config to the safetensors file ``out`` (see :mod:`.checkpoint`),
        after building the network from them as a run would (when timm is installed)."""
        def check(cfg: dict, weights: dict):
            return build_network(cfg, weights, source=f"The checkpoint {src}")

        usable = importlib.util.find_spec("timm") is not None
        summary = convert_to_safetensors(src, out, trust=trust, check=check if usable else None)
        loaded = summary.pop("checked")
        if loaded is not None:
            summary.update(backbone=loaded.spec.backbone, skipped=loaded.skipped)
        return summary

    def availability(self, params: Pixel3DMMParams) -> str | None:
        net, mask = availability(params.checkpoint), mask_availability(params)
        if net and mask:  # one sentence for both, then one line of what to do for both
            net_why, mask_why = net.split("\n", 1)[0], mask.split("\n", 1)[0]
            return (f"{net_why[:-1]}, and {mask_why[0].lower()}{mask_why[1:]}\n"
                    "To fix: `pip install 'vggtface[models]'` and `vggtface models download`, or use uv=folder, "
                    "or uv.mask=none.")
        return net or mask

    def notice(self, params: Pixel3DMMParams) -> str | None:
        return mask_notice(params)

    def weights(self, params: Pixel3DMMParams) -> list[WeightFile]:
        """uv.ckpt when it comes from the user cache (no parameter or variable names one), and the mask's files."""
        own = [weight_file()] if checkpoint_path(params.checkpoint) == cache_checkpoint() else []
        return own + mask_weights(params)

    def resources(self, params: Pixel3DMMParams) -> dict[str, str]:
        ckpt = checkpoint_path(params.checkpoint)
        if availability(params.checkpoint) or not ckpt.is_file():
            return {"checkpoint": "missing"}  # availability() or the runner's download stops the run with the reason
        return {"checkpoint": quick_identity(ckpt), **mask_resources(params)}

    def run(self, inputs: Inputs, params: Pixel3DMMParams) -> Result:
        frames = inputs["frames"]
        images = frames["images"]
        sources = list(getattr(frames, "attrs", {}).get("sources", []))
        device = pick_device(params.device)
        if params.precision == "float16" and device == "cpu":
            raise UserError("uv.precision=float16 needs a CUDA or MPS device: use bfloat16 or float32 on the CPU.")
        ckpt = checkpoint_path(params.checkpoint)
        key = (str(ckpt), quick_identity(ckpt), device, params.trust_checkpoint)  # a worker loads it once
        loaded = cached_model("pixel3dmm", key, lambda: load_network(ckpt, device, params.trust_checkpoint))
        uv = predict_uv(loaded.net, network_input(images, INPUT_SIZE), device, params.batch_size,
                        params.mirror_ensemble, params.precision)
        mask, occluder, mask_attrs = make_masks(params, images, sources, INPUT_SIZE, device)
        attrs = {"checkpoint": str(ckpt), "device": device, "precision": params.precision,
                 "mirror_ensemble": params.mirror_ensemble, "backbone": loaded.spec.backbone,
                 "skipped_tensors": len(loaded.skipped), **mask_attrs}
        arrays = {"uv": uv, "mask": mask, **({"occluder": occluder} if occluder is not None else {})}
        return Result(arrays=arrays, attrs=attrs)
