"""``frames=auto`` (default): photos, a video or the official preprocessed layout, picked by the input."""

from __future__ import annotations

from typing import ClassVar

from vggtface.plugin import Inputs, Plugin, Result

from .detect import LICENCE as HAAR_LICENCE
from .folder import FolderFrames, run_folder
from .images import run_photos
from .params import VideoFramesParams
from .sources import input_identity, input_kind
from .video import run_video


class AutoFrames(Plugin):
    """Dispatches on the input: a video file (or a folder with one video) -> ``video``; photos, a photo
    list or a folder of photos -> ``images``; a folder with ``mv_image/`` and no photos -> ``folder``."""

    stage: ClassVar[str] = "frames"
    name: ClassVar[str] = "auto"
    version: ClassVar[str] = "1"
    Params = VideoFramesParams
    location_params = ("input",)  # the files enter the fingerprint by content (resources)
    summary: ClassVar[str] = "photos or video, chosen from the input"
    licence: ClassVar[str | None] = HAAR_LICENCE

    def resources(self, params: VideoFramesParams) -> dict[str, str]:
        kind = input_kind(params.input)
        if kind == "folder":
            return FolderFrames().resources(FolderFrames.Params(input=params.input))
        return {"input": input_identity(params.input, params.views), "kind": kind}

    def run(self, inputs: Inputs, params: VideoFramesParams) -> Result:
        kind = input_kind(params.input)
        if kind == "video":
            result = run_video(params)
        elif kind == "folder":
            result = run_folder(params.input, params.views)
        else:
            result = run_photos(params)
        result.attrs["input_kind"] = kind
        return result
