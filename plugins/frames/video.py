"""``frames=video``: V frames sampled uniformly over a video (PyAV), optionally the sharpest per window."""

from __future__ import annotations

from typing import ClassVar

from vggtface.identity import files_identity
from vggtface.plugin import Inputs, Plugin, Result

from .build import build_frames
from .detect import LICENCE as HAAR_LICENCE
from .params import VideoFramesParams
from .readers import sample_video
from .sources import video_path


class VideoFrames(Plugin):
    """Frames of an MP4/MOV/MKV video, rotation metadata honoured, cropped square."""

    stage: ClassVar[str] = "frames"
    name: ClassVar[str] = "video"
    version: ClassVar[str] = "1"
    Params = VideoFramesParams
    location_params = ("input",)  # the file enters the fingerprint by content (resources)
    summary: ClassVar[str] = "V frames spread uniformly over a video (or the sharpest of each window)"
    licence: ClassVar[str | None] = HAAR_LICENCE

    def resources(self, params: VideoFramesParams) -> dict[str, str]:
        return {"input": files_identity([video_path(params.input)])}

    def run(self, inputs: Inputs, params: VideoFramesParams) -> Result:
        return run_video(params)


def run_video(params: VideoFramesParams) -> Result:
    """Sample, decode and crop the frames of the video named by ``params.input``."""
    path = video_path(params.input)
    views = params.views if params.views > 0 else 16
    frames, total = sample_video(path, views, params.sharpest)
    extra: dict = {"video_frames": total, "sampling": "sharpest-in-window" if params.sharpest else "window-middle"}
    if views > total:  # never a silent cut: the clip has fewer frames than asked for
        extra["warnings"] = [
            f"frames.views={views} asks for more frames than the video {path.name} holds: "
            f"all its {total} frames are used."
        ]
    return build_frames(frames, params, params.input, extra)
