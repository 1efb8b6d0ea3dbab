"""Resolve a ``frames.input`` value to photo files or a video file, and hash it for the cache."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Sequence, Union

from vggtface.identity import files_identity, folder_identity
from vggtface.errors import UserError

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".webp", ".bmp", ".tif", ".tiff", ".heic", ".heif")
HEIF_EXTS = (".heic", ".heif")  # phone photos; read through pillow-heif
VIDEO_EXTS = (".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v")
LIST_EXTS = (".txt", ".lst")

InputValue = Union[str, Sequence[str]]


def natural_key(name: str) -> list:
    """Sort key that orders ``view_2`` before ``view_10`` (digit runs compared as numbers)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def is_image(path: Path) -> bool:
    return path.suffix.lower() in IMAGE_EXTS


def is_video(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_EXTS


def _require_input(value: InputValue) -> None:
    if isinstance(value, str) and not value.strip() or not isinstance(value, str) and len(value) == 0:
        raise UserError(
            "No input was given (frames.input is empty): pass the photo folder or video, e.g. `vggtface run PHOTOS -w WS`."
        )


def _read_list_file(path: Path) -> list[Path]:
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        p = Path(line).expanduser()
        out.append(p if p.is_absolute() else (path.parent / p))
    if not out:
        raise UserError(f"The photo list {path} names no files: write one photo path per line.")
    return out


def photo_paths(value: InputValue) -> list[Path]:
    """Photo files named by ``value``: a folder (its images, naturally sorted), a list file, or a list."""
    _require_input(value)
    if not isinstance(value, str):
        paths = [Path(v).expanduser() for v in value]
    else:
        path = Path(value).expanduser()
        if not path.exists():
            raise UserError(f"The input {path} does not exist: give a folder of photos, a photo list or a video.")
        if path.is_dir():
            paths = sorted((p for p in path.iterdir() if p.is_file() and is_image(p)), key=lambda p: natural_key(p.name))
            if not paths:
                raise UserError(
                    f"The folder {path} holds no photos ({', '.join(IMAGE_EXTS)}): give a folder of photos or a video."
                )
            return paths
        if is_video(path):
            raise UserError(f"The input {path} is a video: use frames=auto or frames=video for it.")
        if path.suffix.lower() in LIST_EXTS:
            paths = _read_list_file(path)
        else:
            paths = [path]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise UserError(f"These photos do not exist: {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}; fix the list.")
    return paths


def video_path(value: InputValue) -> Path:
    """The one video file named by ``value`` (a video file, or a folder holding exactly one video)."""
    _require_input(value)
    if not isinstance(value, str):
        if len(value) != 1:
            raise UserError("frames.input names several files; a video input must be one file.")
        value = value[0]
    path = Path(value).expanduser()
    if path.is_dir():
        vids = sorted(p for p in path.iterdir() if p.is_file() and is_video(p))
        if len(vids) != 1:
            raise UserError(f"The folder {path} holds {len(vids)} videos; give the video file itself as the input.")
        return vids[0]
    if not path.is_file():
        raise UserError(f"The video {path} does not exist: check the path given as frames.input.")
    return path


def input_kind(value: InputValue) -> str:
    """``images``, ``video`` or ``folder`` (the official VGGTFace preprocessed layout) for an input value."""
    _require_input(value)
    if not isinstance(value, str):
        return "images"
    path = Path(value).expanduser()
    if not path.exists():
        raise UserError(f"The input {path} does not exist: give a folder of photos, a photo list or a video.")
    if path.is_file():
        if is_video(path):
            return "video"
        if is_image(path) or path.suffix.lower() in LIST_EXTS:
            return "images"
        raise UserError(
            f"The input {path} is neither a photo ({', '.join(IMAGE_EXTS)}), a photo list (.txt) nor a video "
            f"({', '.join(VIDEO_EXTS)})."
        )
    if (path / "mv_image").is_dir() and not any(is_image(p) for p in path.iterdir() if p.is_file()):
        return "folder"
    files = [p for p in path.iterdir() if p.is_file()]
    if any(is_image(p) for p in files):
        return "images"
    if sum(is_video(p) for p in files) == 1:
        return "video"
    raise UserError(f"The folder {path} holds no photos and no single video: give a folder of photos or a video file.")


def input_identity(value: InputValue) -> str:
    """Identity of the input files: a folder hashes all its files (so a sidecar such as
    ``synthetic.npz`` counts), a list hashes the list file and each listed photo, a video its file."""
    _require_input(value)
    if not isinstance(value, str):
        paths = photo_paths(value)
        return files_identity(paths, [f"{i}:{p.name}" for i, p in enumerate(paths)])  # order + names + bytes, not where
    path = Path(value).expanduser()
    if path.is_dir():
        return folder_identity(path)
    if not path.is_file():
        raise UserError(f"The input {path} does not exist: give a folder of photos, a photo list or a video.")
    if path.suffix.lower() in LIST_EXTS:
        listed = photo_paths(value)
        return files_identity([path, *listed], [path.name, *[f"{i}:{p.name}" for i, p in enumerate(listed)]])
    return files_identity([path])
