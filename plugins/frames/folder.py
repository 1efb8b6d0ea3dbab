"""``frames=folder``: the images of the official VGGTFace preprocessed layout (``mv_image/*.png``).

The official ``preprocess.py`` writes ``<out>/mv_image/<name>.png`` (518 x 518 resizes of the centre
squares), ``<out>/uv/<stem>_uv.npy`` and ``<out>/mask/<stem>.npy``. This plugin takes those images
as they are (sorted by name, as the official loader does); the crop recorded is the identity on
them, since the original photos are not part of the layout.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Union

import numpy as np
from pydantic import Field, field_validator

from vggtface.errors import UserError
from vggtface.identity import files_identity, folder_identity, is_user_file
from vggtface.plugin import Inputs, Params, Plugin, Result

from .readers import read_photo, spread_indices
from .sources import is_image


class FolderFramesParams(Params):
    input: Union[str, list[str]] = Field(
        default="", description="the preprocessed folder (holding mv_image/) or its mv_image folder"
    )
    views: int = Field(
        default=16,
        ge=0,
        description="all images when there are at most this many, else this many spread evenly; 0 = all",
    )

    @field_validator("views")
    @classmethod
    def _two_views_or_all(cls, value: int) -> int:
        if value == 1:
            raise ValueError("one view cannot be solved: give at least 2 (0 = all)")
        return value


def image_folder(value: Union[str, list[str]]) -> Path:
    """The ``mv_image`` folder of a preprocessed layout given the layout or the image folder itself."""
    if not isinstance(value, str) or not value.strip():
        raise UserError("frames.input must be the preprocessed folder (holding mv_image/) for frames=folder.")
    path = Path(value).expanduser()
    if (path / "mv_image").is_dir():
        return path / "mv_image"
    if path.is_dir() and path.name == "mv_image":
        return path
    raise UserError(
        f"The folder {path} has no mv_image/ subfolder: give the output folder of the official preprocess.py."
    )


def layout_images(value: Union[str, list[str]]) -> list[Path]:
    """The layout's images, sorted by file name (the official loader's order)."""
    folder = image_folder(value)

    paths = sorted((p for p in folder.iterdir() if is_image(p) and is_user_file(p)), key=lambda p: p.name)
    if not paths:
        raise UserError(f"The folder {folder} holds no images.")
    return paths


class FolderFrames(Plugin):
    """Images of the official preprocessed layout, unchanged (square, usually 518 x 518)."""

    stage: ClassVar[str] = "frames"
    name: ClassVar[str] = "folder"
    version: ClassVar[str] = "1"
    Params = FolderFramesParams
    location_params = ("input",)  # the files enter the fingerprint by content (resources)
    summary: ClassVar[str] = "images of the official VGGTFace preprocessed layout (mv_image/)"
    licence: ClassVar[str | None] = None

    def resources(self, params: FolderFramesParams) -> dict[str, str]:
        """The mv_image files, and the layout's uv/, mask/ and occluder/ files too: ``uv=folder`` without
        ``uv.path`` reads them through this artifact's input, so they must enter its fingerprint."""
        images = image_folder(params.input)
        out = {"input": files_identity(layout_images(params.input))}
        for sub in ("uv", "mask", "occluder"):
            if (images.parent / sub).is_dir():
                out[sub] = folder_identity(images.parent / sub)
        return out

    def run(self, inputs: Inputs, params: FolderFramesParams) -> Result:
        return run_folder(params.input, params.views)


def run_folder(value: Union[str, list[str]], views: int) -> Result:
    """The selected layout images as square frames with identity crops."""
    paths = layout_images(value)
    paths = [paths[i] for i in spread_indices(len(paths), views)]
    if len(paths) < 2:
        raise UserError(f"Only {len(paths)} image(s) in {image_folder(value)}: at least 2 views are needed.")
    images = []
    for p in paths:
        try:
            img = read_photo(p)
        except Exception as exc:
            raise UserError(f"Cannot read {p} ({type(exc).__name__}: {exc}); fix or remove it.") from None
        if img.shape[0] != img.shape[1] or (images and img.shape != images[0].shape):
            raise UserError(
                f"The image {p} is {img.shape[1]}x{img.shape[0]}; every mv_image must be square and of one size "
                "(expected "
                f"{images[0].shape[1] if images else img.shape[0]}x{images[0].shape[0] if images else img.shape[0]})."
            )
        images.append(img)
    s = images[0].shape[0]
    crop = np.tile(np.array([[0.0, 0.0, s, 1.0]], dtype=np.float32), (len(images), 1))
    attrs = {
        "sources": [str(p) for p in paths],
        "input": value,
        "crop_mode": "identity",
        "source_sizes": [[s, s]] * len(images),
        "dropped": [],
        "note": "crops are relative to the mv_image files (the official centre squares, resized)",
    }
    return Result(arrays={"images": np.stack(images), "crop": crop}, attrs=attrs)
