"""Make the uv stage's mask by the chosen method (``facer``, ``ellipse``, ``none`` or ``file``).

``mask=facer`` (the default) needs pyfacer and its two model files; where either is missing
(pyfacer not installed, or its files not downloaded and the run offline) the mask is made by
:data:`FALLBACK` instead, with a warning that says what is missing and what it costs
(:data:`FALLBACK_COST`, measured on the benchmark families).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vggtface.device import pick_device
from vggtface.errors import UserError
from vggtface.identity import folder_identity, quick_identity
from vggtface.imaging import resize_squares
from vggtface.model_cache import cached_model

from .ellipse import ellipse_masks
from .facer_parser import FacerMasker, declared_files, named_files_missing, unusable, weight_files
from .files import read_mask_folder
from .params import MaskParams

FALLBACK = "none"
"""The mask made instead of ``facer`` where facer cannot run: all ones."""
FALLBACK_COST = (
    "on the synthetic benchmark families that costs about 1-4 % per-vertex and 5-7 % chamfer error against "
    "face-parser-like masks, more on photos where hair, hands or a busy background would have been masked out"
)
"""What the fallback costs, for the warning (figures and command: the benchmark notes)."""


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


def mask_weights(params: MaskParams) -> list:
    """The model files the mask reads (``mask=facer``: pyfacer's two, optional), as ``Plugin.weights`` declares them."""
    if params.mask != "facer":
        return []
    return declared_files(params.facer_detector_weights, params.facer_parser_weights)


def fallback_warning(params: MaskParams) -> str | None:
    """The warning when ``mask=facer`` falls back (what is missing, what it costs, the fix), or None."""
    if params.mask != "facer":
        return None
    why = unusable(params.facer_detector_weights, params.facer_parser_weights)
    if why is None:
        return None
    return (f"uv.mask=facer cannot run ({why}), so every pixel counts as face (uv.mask={FALLBACK}): {FALLBACK_COST}; "
            "`pip install 'vggtface[models]'` and `vggtface models download facer` bring the face parser back, "
            f"or set uv.mask={FALLBACK} to choose this without the warning.")


def mask_notice(params: MaskParams) -> str | None:
    """What ``vggtface plugins`` says when ``mask=facer`` will fall back (None otherwise)."""
    if params.mask != "facer":
        return None
    why = unusable(params.facer_detector_weights, params.facer_parser_weights)
    if why is None:
        return None
    return f"runs, but uv.mask=facer falls back to uv.mask={FALLBACK} ({why}): `vggtface models` says what to fetch"


def mask_availability(params: MaskParams) -> str | None:
    if params.mask == "facer":  # pyfacer or its downloadable files missing: the fallback, not an error
        return named_files_missing(params.facer_detector_weights, params.facer_parser_weights)
    if params.mask == "file" and not params.mask_path:
        return "uv.mask=file needs uv.mask_path, the folder of masks."
    if params.mask == "file" and not Path(params.mask_path).expanduser().is_dir():
        return f"the mask folder {params.mask_path} does not exist: set uv.mask_path to a folder of masks."
    return occluder_availability(params)


def occluder_availability(params: MaskParams) -> str | None:
    """Why ``occluder_path`` cannot be read (it needs ``mask=file`` and an existing folder), or None."""
    if params.occluder_path and params.mask != "file":
        return f"uv.occluder_path is read with uv.mask=file only (this run has uv.mask={params.mask}): leave it empty."
    if params.occluder_path and not Path(params.occluder_path).expanduser().is_dir():
        return (f"the occluder folder {params.occluder_path} does not exist: set uv.occluder_path to a folder of "
                "occluder masks, or leave it empty.")
    return None


def mask_resources(params: MaskParams) -> dict[str, str]:
    """Identities of the files the mask reads (facer weights or the mask folder)."""
    if params.mask == "facer":
        why = unusable(params.facer_detector_weights, params.facer_parser_weights)
        if why is not None:
            return {"mask_fallback": f"{FALLBACK} ({why})"}
        det, par = weight_files(params.facer_detector_weights, params.facer_parser_weights)
        return {"facer_detector": quick_identity(det), "facer_parser": quick_identity(par)}
    if params.mask == "file":
        folder = Path(params.mask_path).expanduser()
        out = {"mask_files": folder_identity(folder) if folder.is_dir() else "missing"}
        if params.occluder_path:
            occ = Path(params.occluder_path).expanduser()
            out["occluder_files"] = folder_identity(occ) if occ.is_dir() else "missing"
        return out
    return {}


def make_masks(
    params: MaskParams, images: np.ndarray, sources: Sequence[Any], size: int, device: str
) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """Face masks [V,size,size] float32 in [0,1] for crops ``images`` u8 [V,S,S,3], the occluder masks
    (same shape; what may hide the face: ``mask=facer``, or ``mask=file`` with ``occluder_path``; else None)
    and attrs describing them."""
    v = images.shape[0]
    warning = fallback_warning(params)
    method = FALLBACK if warning else params.mask
    extra = {"mask_requested": "facer", "warnings": [warning]} if warning else {}
    if method == "none":
        return np.ones((v, size, size), dtype=np.float32), None, {"mask": "none", **extra}
    if method == "ellipse":
        masks, found = ellipse_masks(np.asarray(images), size)
        missing = [i for i, f in enumerate(found) if not f]
        return masks, None, {"mask": "ellipse", "mask_no_face_views": missing, **extra}
    if params.mask == "file":
        if not params.mask_path:
            raise UserError("uv.mask=file needs uv.mask_path, the folder of masks.")

        stems = view_stems(sources, v)
        masks, used = read_mask_folder(Path(params.mask_path).expanduser(), stems, size)
        attrs = {"mask": "file", "mask_files": used}
        occluder = None
        if params.occluder_path:
            occluder, attrs["occluder_files"] = read_mask_folder(Path(params.occluder_path).expanduser(), stems, size)
        return masks, occluder, attrs

    device = pick_device(device)
    files = weight_files(params.facer_detector_weights, params.facer_parser_weights)
    key = (*(str(f) for f in files), *(quick_identity(f) for f in files), device, params.facer_bbox_scale)
    masker = cached_model(  # a worker loads the detector and parser once
        "facer",
        key,
        lambda: FacerMasker(
            device, params.facer_detector_weights, params.facer_parser_weights, params.facer_bbox_scale
        ),
    )
    masks, occluder, found = masker.masks(resize_squares(images, size))
    missing = [i for i, f in enumerate(found) if not f]
    if missing:
        import logging

        logging.getLogger("vggtface.uv").warning(
            "no face found by the face parser in view(s) %s: mask left empty", missing
        )
    return masks, occluder, {"mask": "facer", "mask_no_face_views": missing}
