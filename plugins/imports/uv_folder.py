"""``uv=folder``: UV maps (and masks) of the official VGGTFace preprocessed layout.

Layout written by the official ``preprocess.py``: ``uv/<stem>_uv.npy`` (512 x 512 x 2 float in
[0,1], Pixel3DMM after the mirror ensemble), ``mask/<stem>.npy`` (518 x 518 soft face mask),
``mv_image/<stem>.png``. Views are matched to the frames by file stem (``frames=folder`` names
them), else taken in sorted order. Masks are divided by their maximum, as the official loader
does, and resized to the UV resolution (both cover the same square crop). An ``occluder/<stem>.npy``
folder beside ``mask/`` (not the official scripts'; what may hide the face, e.g. a face parser's
hair, hat, glasses, ears and neck, in [0,1]) is read where present, as ``uv=pixel3dmm`` makes it.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from vggtface.errors import UserError
from vggtface.identity import folder_identity
from vggtface.plugin import Inputs, Plugin, Result, WeightFile
from vggtface.masks.choose import (
    make_masks,
    mask_availability,
    mask_resources,
    mask_weights,
    occluder_availability,
    view_stems,
)
from vggtface.masks.files import match_files, read_mask_folder
from vggtface.masks.params import MaskParams


class FolderUVParams(MaskParams):
    path: str = Field(
        default="", description="the preprocessed folder (holding uv/ and mask/); empty: the frames' input folder"
    )
    mask: Literal["facer", "ellipse", "none", "file"] = Field(
        default="file",
        description="file: the layout's mask/ (or mask_path); facer: parse the frames again; ellipse: around the face "
        "OpenCV's Haar cascades find; none: all ones",
    )


def layout_folder(params: FolderUVParams, frames: object | None) -> Path:
    if params.path:
        path = Path(params.path).expanduser()
    else:
        given = getattr(frames, "attrs", {}).get("input") if frames is not None else None
        if not isinstance(given, str):
            raise UserError("uv=folder needs uv.path, the preprocessed folder holding uv/ and mask/.")
        path = Path(given).expanduser()
        if path.name == "mv_image":
            path = path.parent
    if not (path / "uv").is_dir():
        raise UserError(
            f"The folder {path} has no uv/ subfolder: set uv.path to the output folder of the official preprocess.py."
        )
    return path


def occluder_folder(params: FolderUVParams, folder: Path) -> Path | None:
    """The occluder masks of the layout's ``mask=file``: ``uv.occluder_path``, else the layout's
    ``occluder/`` where it has one, else None."""
    if params.occluder_path:
        return Path(params.occluder_path).expanduser()
    return folder / "occluder" if (folder / "occluder").is_dir() else None


def read_uv_folder(folder: Path, stems: list[str]) -> tuple[np.ndarray, list[str]]:
    """UV maps [V,H,W,2] float32 in [0,1] from ``folder/<stem>_uv.npy``; errors name the file."""
    paths = match_files(folder, stems, exts=(".npy",), suffix="_uv")
    maps = []
    for p in paths:
        try:
            arr = np.load(p, allow_pickle=False)
        except Exception as exc:
            raise UserError(f"Cannot read the UV map {p} ({type(exc).__name__}: {exc}).") from None
        expected = maps[0].shape if maps else None
        if arr.ndim != 3 or arr.shape[-1] != 2 or arr.shape[0] != arr.shape[1] or (expected and arr.shape != expected):
            want = (
                f"[{expected[0]},{expected[1]},2]"
                if expected
                else "[H,W,2] square (512,512,2 from the official scripts)"
            )
            raise UserError(f"The UV map {p} has shape {list(arr.shape)}, expected {want}.")
        if arr.dtype.kind != "f" or not np.all(np.isfinite(arr)):
            raise UserError(f"The UV map {p} must hold finite floats (it has dtype {arr.dtype}).")
        maps.append(np.clip(arr.astype(np.float32), 0.0, 1.0))
    return np.stack(maps), [str(p) for p in paths]


class FolderUV(Plugin):
    """UV maps and masks from the official preprocessed layout (no model)."""

    stage: ClassVar[str] = "uv"
    name: ClassVar[str] = "folder"
    version: ClassVar[str] = "1"
    Params = FolderUVParams
    location_params = ("path", "mask_path", "occluder_path")  # the files enter the fingerprint by content (resources)
    summary: ClassVar[str] = "import UV maps + masks of the official VGGTFace preprocessed layout (uv/, mask/)"
    licence: ClassVar[str | None] = (
        "imported UV maps and masks keep the terms of the models that made them (the official scripts: "
        "Pixel3DMM, CC BY-NC 4.0; pyfacer's FaRL parser, trained on CelebAMask-HQ, non-commercial)"
    )

    def availability(self, params: FolderUVParams) -> str | None:
        if params.path and not (Path(params.path).expanduser() / "uv").is_dir():
            return (
                f"the folder {params.path} has no uv/ subfolder: set uv.path to the output folder of the official "
                "preprocess.py."
            )
        if params.mask != "file" or params.mask_path:
            return mask_availability(params)
        return occluder_availability(params)

    def weights(self, params: FolderUVParams) -> list[WeightFile]:
        return mask_weights(params)  # mask=facer only

    def resources(self, params: FolderUVParams) -> dict[str, str]:
        out: dict[str, str] = {}
        if params.path and (Path(params.path).expanduser() / "uv").is_dir():
            folder = Path(params.path).expanduser()
            out["uv_files"] = folder_identity(folder / "uv")
            if params.mask == "file" and not params.mask_path and (folder / "mask").is_dir():
                out["mask_files"] = folder_identity(folder / "mask")
                occ = occluder_folder(params, folder)
                if occ is not None:
                    out["occluder_files"] = folder_identity(occ)
        if params.mask != "file" or params.mask_path:
            out.update(mask_resources(params))
        return out

    def run(self, inputs: Inputs, params: FolderUVParams) -> Result:
        frames = inputs.get("frames")
        folder = layout_folder(params, frames)
        if frames is not None and getattr(frames, "attrs", {}).get("crop_mode") == "face":
            raise UserError(
                "uv=folder holds UV maps of the official centre crops, but the frames were cropped around the face: "
                "use frames.crop=center (or frames=folder)."
            )
        sources = list(getattr(frames, "attrs", {}).get("sources", [])) if frames is not None else []
        v = int(frames.shape("images")[0]) if frames is not None else len(list((folder / "uv").glob("*_uv.npy")))
        stems = view_stems(sources, v)
        uv, uv_files = read_uv_folder(folder / "uv", stems)
        size = uv.shape[1]
        attrs: dict = {"source": str(folder), "uv_files": uv_files}
        if params.mask == "file" and not params.mask_path:
            if not (folder / "mask").is_dir():
                raise UserError(
                    f"The folder {folder} has no mask/ subfolder: add the masks, or set uv.mask=facer or uv.mask=none."
                )
            mask, used = read_mask_folder(folder / "mask", stems, size, normalise=True)
            attrs.update({"mask": "file", "mask_files": used})
            occluder, occ = None, occluder_folder(params, folder)
            if occ is not None:
                occluder, attrs["occluder_files"] = read_mask_folder(occ, stems, size)
        else:
            if frames is None and params.mask in ("facer", "ellipse"):
                raise UserError(f"uv=folder with uv.mask={params.mask} needs the frames stage.")
            images = frames["images"] if frames is not None else np.zeros((v, size, size, 3), np.uint8)
            mask, occluder, mask_attrs = make_masks(params, images, sources, size, "auto")
            attrs.update(mask_attrs)
        arrays = {"uv": uv, "mask": mask, **({"occluder": occluder} if occluder is not None else {})}
        return Result(arrays=arrays, attrs=attrs)
