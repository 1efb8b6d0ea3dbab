"""``frames=images``: photos from a folder, a list file or a list of paths."""

from __future__ import annotations

from typing import ClassVar

from vggtface.plugin import Inputs, Plugin, Result

from .build import build_frames
from .detect import LICENCE as HAAR_LICENCE
from .params import FramesParams
from .readers import read_photos, spread_indices
from .sources import ignored_videos, photo_paths, photos_identity


class ImageFrames(Plugin):
    """Photos (JPEG/PNG/WebP/...), EXIF orientation applied, naturally sorted by name, cropped square."""

    stage: ClassVar[str] = "frames"
    name: ClassVar[str] = "images"
    version: ClassVar[str] = "1"
    Params = FramesParams
    location_params = ("input",)  # the files enter the fingerprint by content (resources)
    summary: ClassVar[str] = "photos (folder, list file or paths), centre or face-detected square crops"
    licence: ClassVar[str | None] = HAAR_LICENCE

    def resources(self, params: FramesParams) -> dict[str, str]:
        return {"input": photos_identity(params.input, params.views)}

    def run(self, inputs: Inputs, params: FramesParams) -> Result:
        return run_photos(params)


def run_photos(params: FramesParams) -> Result:
    """Select, decode and crop the photos named by ``params.input``."""
    paths = photo_paths(params.input)
    chosen = spread_indices(len(paths), params.views)
    frames, bad = read_photos([paths[i] for i in chosen], params.skip_bad)
    extra: dict = {"photos_total": len(paths), "dropped": [dict(b, reason="unreadable: " + b["reason"]) for b in bad]}
    if len(chosen) < len(paths):  # say what was kept and why, never a silent cut
        why = (
            f"frames.views={params.views} keeps {len(chosen)} of {len(paths)} photos spread evenly over the sorted "
            "names"
        )
        keep = set(chosen)
        extra["dropped"] += [
            {"source": str(p), "reason": f"not selected: {why}"} for i, p in enumerate(paths) if i not in keep
        ]
        extra["warnings"] = [f"{why}; set frames.views=0 to use all {len(paths)}."]
    videos = ignored_videos(params.input)
    if videos:  # a folder of photos with a clip beside them: the photos are the input, say so
        names = ", ".join(v.name for v in videos[:3]) + (" ..." if len(videos) > 3 else "")
        extra.setdefault("warnings", []).append(
            f"The folder {params.input} holds photos and {len(videos)} video(s) ({names}): the {len(paths)} photos "
            "are used and the video is not; give the video file itself as the input to use it."
        )
        extra["ignored_videos"] = [str(v) for v in videos]
    return build_frames(frames, params, params.input, extra)
