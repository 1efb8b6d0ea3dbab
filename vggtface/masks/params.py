"""Mask options shared by the ``uv`` plugins (``mask=facer|none|file``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from vggtface.plugin import Params


class MaskParams(Params):
    """How the soft face mask in [0, 1] beside the UV map is made (the tracks stage thresholds it)."""

    mask: Literal["facer", "ellipse", "none", "file"] = Field(
        default="facer",
        description="facer: pyfacer face parsing (RetinaFace + FaRL CelebAMask-HQ), skin/brows/nose/mouth/lips kept "
        "(without pyfacer or its files: all ones, with a warning); ellipse: a soft ellipse around the face "
        "OpenCV's Haar cascades find (all ones where none); none: every pixel 1; file: read masks from mask_path",
    )
    mask_path: str = Field(
        default="",
        description="mask=file: folder of masks (<stem>.npy float, or <stem>.png 8/16-bit), matched to the views "
        "by file stem, else in sorted order",
    )
    occluder_path: str = Field(
        default="",
        description="mask=file: folder of occluder masks in [0,1] named as the masks (what may hide the face: hair, "
        "a hat, glasses; the solve's silhouette counts them as inside the face); empty: none",
    )
    facer_detector_weights: str = Field(
        default="", description="mask=facer: local RetinaFace mobilenet weights (default: pyfacer's torch-hub cache)"
    )
    facer_parser_weights: str = Field(
        default="", description="mask=facer: local FaRL celebm/448 parser weights (default: pyfacer's torch-hub cache)"
    )
    facer_bbox_scale: float = Field(
        default=1.25,
        gt=0.0,
        description="mask=facer: face box scale passed to parsers that accept bbox_scale_factor (the reference uses "
            "1.25)",
    )
