"""Where Pixel3DMM's released UV checkpoint comes from and where it is kept.

The file is the ``uv.ckpt`` that the official ``install_preprocessing_pipeline.sh`` fetches
from Google Drive; it is kept in the user cache (``<user cache>/models/pixel3dmm/uv.ckpt``)
unless ``uv.checkpoint``, ``PIXEL3DMM_UV_CKPT`` or ``PIXEL3DMM_CODE_BASE`` name another one.
No checksum is published: the sha256 of the first complete download is recorded and checked
afterwards (``vggtface.downloads``).
"""

from __future__ import annotations

from vggtface.plugin import WeightFile

from .loader import cache_checkpoint

GDRIVE_ID = "1SDV_8_qWTe__rX_8e4Fi-BE3aES0YzJY"
"""The Google Drive file id of ``uv.ckpt`` in the official install script."""
APPROX_BYTES = 2_100_000_000
"""About 2.1 GB (a third-party manifest's figure, not verified here)."""
LICENCE = "CC BY-NC 4.0, non-commercial (github.com/SimonGiebenhain/pixel3dmm)"


def weight_file() -> WeightFile:
    return WeightFile(
        name="pixel3dmm-uv",
        group="pixel3dmm",
        purpose="Pixel3DMM UV network",
        licence=LICENCE,
        path=cache_checkpoint(),
        gdrive_id=GDRIVE_ID,
        size=APPROX_BYTES,
        local_param="uv.checkpoint",
    )
