"""Turn decoded frames into the ``frames`` artifact: pick views, detect faces, crop, record."""

from __future__ import annotations

import logging
from typing import Any, Sequence

import numpy as np

from vggtface.errors import UserError
from vggtface.plugin import Result

from .crop import center_square, extract_crops, face_squares
from .detect import HaarFaceDetector
from .params import FramesParams
from .readers import Frame

log = logging.getLogger("vggtface.frames")

ENLARGED = 2.0
"""A crop enlarged more than this factor to the common stored size is reported in the warnings."""


def _describe(source: Any) -> str:
    if isinstance(source, dict):
        return f"{source.get('video')} frame {source.get('index')} (t={source.get('time')} s)"
    return str(source)


def detect_faces(frames: Sequence[Frame]) -> list:
    """Face box (or None) per frame with the bundled Haar detector (position-checked across
    neighbouring frames when the frames come from one video)."""
    temporal = bool(frames) and all(isinstance(f.source, dict) and "video" in f.source for f in frames)
    return HaarFaceDetector().detect_capture([f.image for f in frames], temporal=temporal)


def build_frames(frames: Sequence[Frame], params: FramesParams, input_value: Any, extra: dict | None = None) -> Result:
    """The frames Result for decoded ``frames`` (already the selected views) under ``params``."""
    attrs: dict[str, Any] = dict(extra or {})
    dropped: list[dict] = list(attrs.pop("dropped", []))
    frames = list(frames)
    if len(frames) < 2:
        raise UserError(
            f"Only {len(frames)} usable frame(s) in {_input_text(input_value)}: at least 2 views of the face are "
            "needed."
        )
    sizes_wh = np.array([[f.image.shape[1], f.image.shape[0]] for f in frames], dtype=np.int64)
    faces_info: list[dict] | None = None
    if params.crop == "center":
        squares = np.array([center_square(int(w), int(h)) for w, h in sizes_wh], dtype=np.int64)
    else:
        boxes = detect_faces(frames)
        keep = [i for i, b in enumerate(boxes) if b is not None or params.no_face == "center"]
        for i, b in enumerate(boxes):
            if b is None:
                what = "dropped" if params.no_face == "drop" else "kept with a centred crop"
                log.warning("no face found in %s: %s", _describe(frames[i].source), what)
                if params.no_face == "drop":
                    dropped.append({"source": frames[i].source, "reason": "no face found"})
        found = sum(b is not None for b in boxes)
        if found < 2:
            raise UserError(
                f"A face was found in only {found} of {len(frames)} frames of {_input_text(input_value)}: at least 2 "
                "are "
                "needed; use frames with a clearly visible face, or frames.crop=center."
            )
        frames = [frames[i] for i in keep]
        boxes = [boxes[i] for i in keep]
        sizes_wh = sizes_wh[keep]
        centers = np.array([b.center if b is not None else (np.nan, np.nan) for b in boxes], dtype=np.float64)
        fsizes = np.array([b.size if b is not None else np.nan for b in boxes], dtype=np.float64)
        squares, _ = face_squares(centers, fsizes, sizes_wh, params.margin, shift=params.border == "shift")
        faces_info = [b.to_json() if b is not None else None for b in boxes]
        attrs["faces_found"] = found
    images, crop = extract_crops([f.image for f in frames], squares, params.max_size)
    enlarged = np.flatnonzero(crop[:, 3] > ENLARGED)
    if enlarged.size:  # photos of mixed resolution: say which views hold less detail than the stored size
        worst = int(enlarged[np.argmax(crop[enlarged, 3])])
        attrs.setdefault("warnings", []).append(
            f"{enlarged.size} of {len(frames)} crops are enlarged more than {ENLARGED:g}x to the common "
            f"{images.shape[1]} px (most: {_describe(frames[worst].source)}, a {int(crop[worst, 2])} px crop, "
            f"{float(crop[worst, 3]):.1f}x): "
            "those views hold less detail than the others; use photos of similar resolution."
        )
    attrs.update(
        {
            "sources": [f.source for f in frames],
            "input": input_value if isinstance(input_value, str) else [str(v) for v in input_value],
            "crop_mode": params.crop,
            "source_sizes": sizes_wh.tolist(),
            "dropped": dropped,
        }
    )
    if faces_info is not None:
        attrs["faces"] = faces_info
    infos = [f.info for f in frames]
    if any(infos):
        attrs["frame_info"] = infos
    return Result(arrays={"images": images, "crop": crop}, attrs=attrs)


def _input_text(value: Any) -> str:
    return value if isinstance(value, str) else f"the {len(value)} listed photos"
