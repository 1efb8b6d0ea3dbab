"""Read a folder of masks (``mask=file``, and the official layout's ``mask/<stem>.npy``)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from vggtface.errors import UserError

MASK_EXTS = (".npy", ".png", ".jpg", ".jpeg", ".webp", ".tif", ".tiff", ".bmp")


def read_mask_file(path: Path) -> np.ndarray:
    """A mask [H,W] float32 from .npy (float, or bool/integers) or an image (8-bit /255, 16-bit /65535)."""
    if path.suffix.lower() == ".npy":
        arr = np.load(path, allow_pickle=False)
        if arr.ndim == 3 and arr.shape[-1] == 1:
            arr = arr[..., 0]
        if arr.ndim != 2:
            raise UserError(f"The mask {path} has shape {list(arr.shape)}, expected [H,W].")
        if arr.dtype == np.bool_:
            return arr.astype(np.float32)
        if arr.dtype.kind in "ui" and arr.max(initial=0) > 1:
            return (arr.astype(np.float64) / (65535.0 if arr.max() > 255 else 255.0)).astype(np.float32)
        return arr.astype(np.float32)
    from PIL import Image

    with Image.open(path) as im:
        arr = np.asarray(im)
    if arr.ndim == 3:
        arr = arr[..., 0]
    top = 65535.0 if arr.dtype == np.uint16 or arr.max(initial=0) > 255 else 255.0
    if arr.dtype == np.bool_:
        top = 1.0
    return (arr.astype(np.float64) / top).astype(np.float32)


def resize_mask(mask: np.ndarray, size: int) -> np.ndarray:
    """Bilinear resize of a square mask to size x size (edge-aligned, as cv2)."""
    if mask.shape == (size, size):
        return mask.astype(np.float32)
    import cv2

    return cv2.resize(mask.astype(np.float32), (size, size), interpolation=cv2.INTER_LINEAR)


def match_files(folder: Path, stems: Sequence[str], exts: Sequence[str] = MASK_EXTS, suffix: str = "") -> list[Path]:
    """One file per view: ``<stem><suffix><ext>`` when every view has one, else the folder's files in
    sorted order (their number must equal the number of views)."""
    if not folder.is_dir():
        raise UserError(f"The mask folder {folder} does not exist: give a folder of masks (uv.mask_path).")
    files = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in exts), key=lambda p: p.name)
    by_stem: dict[str, Path] = {}
    for p in files:
        by_stem.setdefault(p.name[: -len(p.suffix)], p)
    named = [by_stem.get(f"{s}{suffix}") for s in stems]
    if stems and all(n is not None for n in named):
        return [n for n in named if n is not None]
    if len(files) != len(stems):
        raise UserError(
            f"The folder {folder} holds {len(files)} file(s) ({', '.join(exts)}) but there are {len(stems)} views, and "
            f"their names do not match the view names ({', '.join(list(stems)[:3])} ...): give one file per view."
        )
    return files


def read_mask_folder(
    folder: Path, stems: Sequence[str], size: int, normalise: bool = False
) -> tuple[np.ndarray, list[str]]:
    """Masks [V,size,size] float32 in [0,1] for the views named ``stems``; the files used.

    ``normalise`` divides each mask by its maximum (the official loader does this for its masks).
    """
    paths = match_files(folder, stems)
    out = np.empty((len(paths), size, size), dtype=np.float32)
    for i, p in enumerate(paths):
        m = read_mask_file(p)
        if not np.all(np.isfinite(m)):
            raise UserError(f"The mask {p} holds non-finite values.")
        if m.shape[0] != m.shape[1]:
            raise UserError(f"The mask {p} is {m.shape[1]}x{m.shape[0]}; masks must be square like the crops.")
        if normalise and m.max() > 0:
            m = m / m.max()
        out[i] = np.clip(resize_mask(m, size), 0.0, 1.0)
    return out, [str(p) for p in paths]
