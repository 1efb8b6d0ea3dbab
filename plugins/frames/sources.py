"""Resolve a ``frames.input`` value to photo files or a video file, and hash it for the cache.

What keys the input (:func:`input_identity`) is what the frames stage reads: for photos the
names of the photo files in their sorted order (they decide the selection and are listed in
the artifact) and the bytes of the photos that ``frames.views`` selects; for a video, its bytes.
Hidden files, OS metadata (``.DS_Store``, ``Thumbs.db``, ``._IMG_1.jpg``), files that are no
photo (``notes.txt``, a workspace inside the folder) and file times or permissions do not
enter it; the frame-selection parameters enter the fingerprint as params.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Sequence, Union

from vggtface.errors import UserError
from vggtface.identity import files_identity, is_user_file

from .readers import spread_indices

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


def folder_photos(folder: Path) -> list[Path]:
    """The photos directly in ``folder`` (user files with a photo extension), naturally sorted."""
    return sorted((p for p in folder.iterdir() if is_image(p) and is_user_file(p)), key=lambda p: natural_key(p.name))


def folder_videos(folder: Path) -> list[Path]:
    """The videos directly in ``folder`` (user files with a video extension), sorted by name."""
    return sorted(p for p in folder.iterdir() if is_video(p) and is_user_file(p))


def _require_input(value: InputValue) -> None:
    if isinstance(value, str) and not value.strip() or not isinstance(value, str) and len(value) == 0:
        raise UserError(
            "No input was given (frames.input is empty): pass the photo folder or video, e.g. `vggtface run PHOTOS -w "
            "WS`."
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
            paths = folder_photos(path)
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
        raise UserError(
            f"These photos do not exist: {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}; fix the list."
        )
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
        vids = folder_videos(path)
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
    photos = folder_photos(path)
    if (path / "mv_image").is_dir() and not photos:
        return "folder"
    if photos:
        return "images"
    videos = folder_videos(path)
    if len(videos) == 1:
        return "video"
    if videos:
        raise UserError(
            f"The folder {path} holds {len(videos)} videos and no photos: give one video file itself as the input."
        )
    raise UserError(f"The folder {path} holds no photos and no video: give a folder of photos or a video file.")


def ignored_videos(value: InputValue) -> list[Path]:
    """Videos in a photo folder given as the input: the photos are used, these are not."""
    if not isinstance(value, str):
        return []
    path = Path(value).expanduser()
    return folder_videos(path) if path.is_dir() and folder_photos(path) else []


def photos_identity(value: InputValue, views: int = 0) -> str:
    """Identity of the photos the frames stage reads of ``value``: the photo names in their
    order and the bytes of the ``views`` photos selected (0: all). Where the files are is not
    part of it (a moved folder keeps its cache)."""
    paths = photo_paths(value)
    chosen = spread_indices(len(paths), views)
    names = hashlib.sha256("\0".join(p.name for p in paths).encode("utf-8")).hexdigest()
    return f"photos:{names}:" + files_identity([paths[i] for i in chosen], [f"{i}:{paths[i].name}" for i in chosen])


def input_identity(value: InputValue, views: int = 0) -> str:
    """Identity of what the frames stage reads of ``value`` (see the module docstring): the
    video's bytes for a video input, else :func:`photos_identity`."""
    if input_kind(value) == "video":
        return files_identity([video_path(value)])
    return photos_identity(value, views)
