"""Parameters shared by the ``frames`` plugins (photos, video, auto)."""

from __future__ import annotations

from typing import Literal, Union

from pydantic import Field, field_validator

from vggtface.plugin import Params


class FramesParams(Params):
    """Where the frames come from and how each is cropped to a square."""

    input: Union[str, list[str]] = Field(
        default="",
        description="folder of photos, a .txt file listing photos (one path per line), a list of photo paths, "
        "or a video file (set by `vggtface run INPUT`)",
    )
    views: int = Field(
        default=16,
        ge=0,
        description="views to keep: a video gives this many frames spread uniformly over the clip; photos: all "
        "when there are at most this many, else this many spread evenly over the sorted names; 0 = all photos "
        "(a video then gives 16)",
    )

    @field_validator("views")
    @classmethod
    def _two_views_or_all(cls, value: int) -> int:
        if value == 1:
            raise ValueError("one view cannot be solved: give at least 2 (0 = all)")
        return value

    crop: Literal["center", "face"] = Field(
        default="center",
        description="center: the centre square (as the reference); face: a square around the detected face, "
        "one size for all frames",
    )
    margin: float = Field(
        default=0.4,
        ge=0.0,
        le=5.0,
        description="crop=face: border added on each side of the face box, as a fraction of the face size",
    )
    border: Literal["shift", "pad"] = Field(
        default="shift",
        description="crop=face near an image edge: shift the square inside the image (pads only when it is "
        "larger than the image), or keep it centred on the face and pad with black",
    )
    no_face: Literal["drop", "center"] = Field(
        default="drop",
        description="crop=face, a frame where no face is found: drop it, or keep it with a centred square "
        "of the common size",
    )
    max_size: int = Field(
        default=1024,
        ge=16,
        description="largest side of the stored square crops in pixels (larger crops are downsampled)",
    )
    skip_bad: bool = Field(
        default=False, description="skip unreadable photos (listed in the artifact) instead of stopping"
    )


class VideoFramesParams(FramesParams):
    """Photos or video; adds the video-only options."""

    sharpest: bool = Field(
        default=False,
        description="video: take the sharpest frame (variance of the Laplacian) of each of the V windows "
        "instead of the window's middle frame",
    )
