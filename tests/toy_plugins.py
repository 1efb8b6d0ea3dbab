"""Small, fast plugins for the first three stages, used by the cache and CLI tests.

They compute simple known functions of their params so tests can check what was stored.
A call counter per class shows whether a stage really ran or was served from the cache.
"""

from __future__ import annotations

import os
import time

import numpy as np
from pydantic import Field

from vggtface.plugin import Params, Plugin, Result

CALLS: dict[str, int] = {}


def _count(name: str) -> None:
    CALLS[name] = CALLS.get(name, 0) + 1


class ToyTemplateParams(Params):
    n: int = Field(4, ge=3, description="Vertices on a fan.")


class ToyTemplate(Plugin):
    stage = "template"
    name = "toy"
    Params = ToyTemplateParams

    def run(self, inputs, params):
        _count("template")
        ang = np.linspace(0, 2 * np.pi, params.n, endpoint=False)
        v = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1).astype(np.float32)
        f = np.array([[0, i, i + 1] for i in range(1, params.n - 1)], np.int32)
        return Result(arrays={"vertices": v, "faces": f, "uvs": (v[:, :2] * 0.5 + 0.5).astype(np.float32)})


class ToyFramesParams(Params):
    input: str = Field("", description="Unused path.")
    views: int = Field(2, ge=1, description="Number of views.")
    value: int = Field(7, ge=0, le=255, description="Fill value of the images.")
    sleep: float = Field(0.0, ge=0.0, description="Seconds to sleep inside run (interrupt tests).")


class ToyFrames(Plugin):
    stage = "frames"
    name = "toy"
    Params = ToyFramesParams

    def run(self, inputs, params):
        _count("frames")
        time.sleep(params.sleep)
        images = np.full((params.views, 8, 8, 3), params.value, np.uint8)
        crop = np.tile(np.array([0, 0, 8, 1], np.float32), (params.views, 1))
        return Result(
            arrays={"images": images, "crop": crop}, attrs={"sources": [f"v{i}" for i in range(params.views)]}
        )


class ToyGeometryParams(Params):
    depth: float = Field(1.0, gt=0.0, description="Constant depth.")
    sleep: float = Field(0.0, ge=0.0, description="Seconds to sleep inside run.")
    bad_views: bool = Field(False, description="Return one view too few (contract test).")


class ToyGeometry(Plugin):
    stage = "geometry"
    name = "toy"
    Params = ToyGeometryParams

    def run(self, inputs, params):
        _count("geometry")
        # VGGTFACE_TOY_SLEEP: a delay outside the params, so a forced re-run keeps the fingerprint
        time.sleep(params.sleep + float(os.environ.get("VGGTFACE_TOY_SLEEP", "0")))
        v = inputs["frames"].shape("images")[0] - (1 if params.bad_views else 0)
        scale = float(inputs["frames"]["images"].mean())
        depth = np.full((v, 4, 4), params.depth * scale, np.float32)
        ext = np.tile(np.eye(3, 4, dtype=np.float32), (v, 1, 1))
        k = np.tile(np.array([[4, 0, 2], [0, 4, 2], [0, 0, 1]], np.float32), (v, 1, 1))
        pts = np.zeros((v, 4, 4, 3), np.float32)
        return Result(
            arrays={"depth": depth, "depth_conf": np.ones_like(depth), "points": pts, "extrinsic": ext, "intrinsic": k}
        )


def register_all() -> None:
    from vggtface import registry

    registry.register("template", "toy", ToyTemplate)
    registry.register("frames", "toy", ToyFrames)
    registry.register("geometry", "toy", ToyGeometry)


TOY_CONFIG = {"template": {"plugin": "toy"}, "frames": {"plugin": "toy"}, "geometry": {"plugin": "toy"}}
