"""Make the uv stage's mask by the chosen method (``facer``, ``none`` or ``file``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vggtface.device import pick_device
from vggtface.errors import UserError
from vggtface.identity import folder_identity, quick_identity
from vggtface.imaging import resize_squares
from vggtface.model_cache import cached_model

from .facer_parser import FacerMasker, availability, weight_files
from .files import read_mask_folder
from .params import MaskParams


def view_stems(sources: Sequence[Any], count: int) -> list[str]:
    """A name per view for matching mask files: the photo's file stem, ``<video stem>_<frame index>``,
    or ``view_<i>`` (two digits) when the frames artifact names no sources."""
    stems = []
    for i in range(count):
        src = sources[i] if i < len(sources) else None
        if isinstance(src, str):
            stems.append(Path(src).stem)
        elif isinstance(src, dict) and "video" in src:
            stems.append(f"{Path(str(src['video'])).stem}_{int(src.get('index', i)):05d}")
        else:
            stems.append(f"view_{i:02d}")
    return stems


def mask_availability(params: MaskParams) -> str | None:
    if params.mask == "facer":
        return availability(params.facer_detector_weights, params.facer_parser_weights)
    if params.mask == "file" and not params.mask_path:
        return "uv.mask=file needs uv.mask_path, the folder of masks."
    if params.mask == "file" and not Path(params.mask_path).expanduser().is_dir():
        return f"the mask folder {params.mask_path} does not exist: set uv.mask_path to a folder of masks."
    return None


def mask_resources(params: MaskParams) -> dict[str, str]:
    """Identities of the files the mask reads (facer weights or the mask folder)."""
    if params.mask == "facer":
        det, par = weight_files(params.facer_detector_weights, params.facer_parser_weights)
        return {"facer_detector": quick_identity(det), "facer_parser": quick_identity(par)}
    if params.mask == "file":
        folder = Path(params.mask_path).expanduser()
        return {"mask_files": folder_identity(folder) if folder.is_dir() else "missing"}
    return {}


def make_masks(
    params: MaskParams, images: np.ndarray, sources: Sequence[Any], size: int, device: str
) -> tuple[np.ndarray, dict]:
    """Masks [V,size,size] float32 in [0,1] for crops ``images`` u8 [V,S,S,3]; attrs describing them."""
    v = images.shape[0]
    if params.mask == "none":
        return np.ones((v, size, size), dtype=np.float32), {"mask": "none"}
    if params.mask == "file":
        if not params.mask_path:
            raise UserError("uv.mask=file needs uv.mask_path, the folder of masks.")

        masks, used = read_mask_folder(Path(params.mask_path).expanduser(), view_stems(sources, v), size)
        return masks, {"mask": "file", "mask_files": used}

    device = pick_device(device)
    files = weight_files(params.facer_detector_weights, params.facer_parser_weights)
    key = (*(str(f) for f in files), *(quick_identity(f) for f in files), device, params.facer_bbox_scale)
    masker = cached_model(  # a worker loads the detector and parser once
        "facer", key, lambda: FacerMasker(device, params.facer_detector_weights, params.facer_parser_weights, params.facer_bbox_scale)
    )
    masks, found = masker.masks(resize_squares(images, size))
    missing = [i for i, f in enumerate(found) if not f]
    if missing:
        import logging

        logging.getLogger("vggtface.uv").warning("no face found by the face parser in view(s) %s: mask left empty", missing)
    return masks, {"mask": "facer", "mask_no_face_views": missing}
