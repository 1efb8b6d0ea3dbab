"""Decode photos (EXIF orientation applied, any mode to RGB) and sample frames from a video."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vggtface.errors import UserError
from vggtface.progress import progress


@dataclass
class Frame:
    """One decoded RGB frame (uint8 [H,W,3]) and where it came from (JSON-serialisable)."""

    image: np.ndarray
    source: Any
    info: dict = field(default_factory=dict)


def read_photo(path: Path) -> np.ndarray:
    """RGB uint8 [H,W,3] of a photo, EXIF orientation applied; gray, palette, 16-bit and alpha converted
    (alpha is dropped, not composited). Raises ``OSError``/``ValueError`` when unreadable."""
    from PIL import Image, ImageOps

    if Path(path).suffix.lower() in (".heic", ".heif"):
        try:
            import pillow_heif
        except ImportError:
            raise ValueError("a HEIC/HEIF photo needs pillow-heif (pip install pillow-heif)") from None
        pillow_heif.register_heif_opener()
    with Image.open(path) as im:
        im.load()
        im = ImageOps.exif_transpose(im)
        if im.mode in ("I;16", "I;16B", "I;16L", "I"):
            arr = np.asarray(im, dtype=np.float64)
            top = 65535.0 if im.mode.startswith("I;16") or arr.max() > 255 else 255.0
            gray = np.clip(np.round(arr * (255.0 / top)), 0, 255).astype(np.uint8)
            return np.repeat(gray[..., None], 3, axis=2)
        if im.mode == "F":
            arr = np.asarray(im, dtype=np.float64)
            gray = np.clip(np.round(arr * (255.0 if arr.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
            return np.repeat(gray[..., None], 3, axis=2)
        if im.mode != "RGB":
            im = im.convert("RGBA").convert("RGB") if im.mode == "P" else im.convert("RGB")
        return np.ascontiguousarray(np.asarray(im, dtype=np.uint8))


def read_photos(paths: Sequence[Path], skip_bad: bool) -> tuple[list[Frame], list[dict]]:
    """Decode every photo; unreadable ones stop with a :class:`UserError` naming them, or are skipped
    (and returned in the second list) when ``skip_bad``."""
    frames: list[Frame] = []
    bad: list[dict] = []
    for p in progress(paths, "frames: reading photos"):
        try:
            img = read_photo(p)
        except Exception as exc:  # PIL raises several types for broken files
            bad.append({"source": str(p), "reason": f"{type(exc).__name__}: {exc}"})
            continue
        frames.append(Frame(img, str(p)))
    if bad and not skip_bad:
        names = ", ".join(f"{Path(b['source']).name} ({b['reason']})" for b in bad[:5])
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        raise UserError(
            f"Cannot read {len(bad)} photo(s): {names}{more}; fix or remove them, or set frames.skip_bad=true to skip "
            "them."
        )
    return frames, bad


def spread_indices(count: int, keep: int) -> list[int]:
    """``keep`` indices spread evenly over ``range(count)``, first and last included (all when keep >= count or 0)."""
    if keep <= 0 or keep >= count:
        return list(range(count))
    if keep == 1:
        return [0]
    return [int(round(i * (count - 1) / (keep - 1))) for i in range(keep)]


def window_edges(count: int, views: int) -> np.ndarray:
    """Integer edges [views+1] of ``views`` equal windows over ``count`` frames."""
    return np.floor(np.linspace(0, count, views + 1) + 1e-9).astype(np.int64)


def window_middles(count: int, views: int) -> list[int]:
    """The middle frame of each of ``views`` equal windows over ``count`` frames (uniform sampling)."""
    return [int((k + 0.5) * count / views) for k in range(views)]


def rotate_for_display(image: np.ndarray, rotation: float) -> np.ndarray:
    """Apply a display-matrix rotation (degrees counter-clockwise, PyAV's ``VideoFrame.rotation``)."""
    k = int(round(float(rotation) / 90.0)) % 4
    return np.ascontiguousarray(np.rot90(image, k)) if k else image


def laplacian_sharpness(gray: np.ndarray, height: int = 360) -> float:
    """Variance of the Laplacian of a gray frame, measured at ``height`` rows (higher = sharper)."""
    import cv2

    h = gray.shape[0]
    if h > height:
        gray = cv2.resize(gray, (max(1, round(gray.shape[1] * height / h)), height), interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(gray, cv2.CV_32F).var())


def _open_video(path: Path):
    import av

    try:
        container = av.open(str(path))
    except Exception as exc:
        raise UserError(
            f"Cannot open the video {path} ({type(exc).__name__}: {exc}); give an MP4/MOV/MKV file."
        ) from None
    if not container.streams.video:
        container.close()
        raise UserError(f"The file {path} has no video stream; give an MP4/MOV/MKV video.")
    stream = container.streams.video[0]
    stream.thread_type = "AUTO"
    return container, stream


def count_video_frames(path: Path) -> int:
    """Number of frames of the first video stream: the container's count, else counted by demuxing."""
    container, stream = _open_video(path)
    try:
        n = int(stream.frames or 0)
        if n <= 0:
            n = sum(1 for pkt in container.demux(stream) if pkt.size)
        return n
    finally:
        container.close()


def sample_video(path: Path, views: int, sharpest: bool) -> tuple[list[Frame], int]:
    """``views`` RGB frames spread uniformly over the clip (the middle frame of each of ``views`` equal
    windows, or its sharpest frame), rotation metadata applied. Returns (frames, total frames)."""
    total = count_video_frames(path)
    if total < 1:
        raise UserError(f"The video {path} holds no frames.")
    views = min(views if views > 0 else total, total)
    edges = window_edges(total, views)
    wanted = window_middles(total, views)
    window_of = np.searchsorted(edges, np.arange(total), side="right") - 1
    best: list[tuple[float, Frame] | None] = [None] * views
    container, stream = _open_video(path)
    last = (total - 1) if sharpest else wanted[-1]
    index = -1
    try:
        for frame in progress(container.decode(stream), f"frames: decoding {path.name}", total=last + 1):
            index += 1
            if index > last or index >= total:
                break
            k = int(window_of[index])
            if sharpest:
                score = laplacian_sharpness(frame.to_ndarray(format="gray"))
                if best[k] is not None and best[k][0] >= score:
                    continue
            elif index != wanted[k]:
                continue
            else:
                score = 0.0
            rgb = rotate_for_display(frame.to_ndarray(format="rgb24"), getattr(frame, "rotation", 0) or 0)
            t = float(frame.time) if frame.time is not None else index / float(stream.average_rate or 1)
            src = {"video": str(path), "time": round(t, 6), "index": index}
            info = {"sharpness": round(score, 3)} if sharpest else {}
            best[k] = (score, Frame(rgb, src, info))
    except UserError:
        raise
    except Exception as exc:
        raise UserError(f"Decoding the video {path} failed at frame {index} ({type(exc).__name__}: {exc}).") from None
    finally:
        container.close()
    frames = [b[1] for b in best if b is not None]
    return frames, total
