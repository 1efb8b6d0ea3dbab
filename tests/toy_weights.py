"""A geometry plugin that needs a downloadable model file (for the tests of downloads on first use).

``geometry=toy-weights`` declares ``toy.bin`` in the user cache (``models/toy/toy.bin``), from
``https://models.invalid/toy.bin`` unless ``VGGTFACE_MODELS_URL_TOY_NET`` points elsewhere (the
tests' local server); its depth is the file's first byte, so a result shows that the file was read.
The file enters the fingerprint by its recorded identity.
"""

from __future__ import annotations

import numpy as np

from vggtface.identity import quick_identity
from vggtface.plugin import Params, Plugin, Result, WeightFile
from vggtface.user_cache import user_cache_dir


def toy_file() -> WeightFile:
    return WeightFile(
        name="toy-net",
        group="toy",
        purpose="toy network",
        licence="test only",
        path=user_cache_dir() / "models" / "toy" / "toy.bin",
        url="https://models.invalid/toy.bin",
        size=None,
    )


class ToyWeightsGeometry(Plugin):
    stage = "geometry"
    name = "toy-weights"
    Params = Params

    def weights(self, params):
        return [toy_file()]

    def resources(self, params):
        path = toy_file().path
        return {"weights": quick_identity(path) if path.is_file() else "missing"}

    def run(self, inputs, params):
        first = float(toy_file().path.read_bytes()[0])
        v = inputs["frames"].shape("images")[0]
        depth = np.full((v, 4, 4), first, np.float32)
        ext = np.tile(np.eye(3, 4, dtype=np.float32), (v, 1, 1))
        k = np.tile(np.array([[4, 0, 2], [0, 4, 2], [0, 0, 1]], np.float32), (v, 1, 1))
        return Result(
            arrays={
                "depth": depth,
                "depth_conf": np.ones_like(depth),
                "points": np.zeros((v, 4, 4, 3), np.float32),
                "extrinsic": ext,
                "intrinsic": k,
            }
        )
