"""``geometry=npz``: cameras and depth from an .npz file (e.g. saved from the official VGGT scripts).

Arrays read: ``depth`` [V,h,w] (or [V,h,w,1]), ``extrinsic`` [V,3,4] (OpenCV camera-from-world;
[V,4,4] accepted), ``intrinsic`` [V,3,3] in pixels of the h x w depth maps; optional ``points``
[V,h,w,3] (world point of each pixel; VGGT's demo name ``world_points_from_depth`` is read too,
its point-head ``world_points`` is not) and ``depth_conf`` [V,h,w]. A leading batch axis of size 1
(as in unsqueezed model outputs) is dropped. ``pixel_centers=integer``
(VGGT's own convention, default) means the intrinsics put pixel centres at integers: the
principal point is shifted by +0.5 into the project's convention (centres at +0.5). Without
``points`` the depth is unprojected at the pixel centres.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from vggtface.errors import UserError
from vggtface.plugin import Inputs, Params, Plugin, Result


class NpzGeometryParams(Params):
    path: str = Field(default="", description=".npz with depth [V,h,w], extrinsic [V,3,4], intrinsic [V,3,3] (+ points, depth_conf)")
    pixel_centers: Literal["integer", "half"] = Field(
        default="integer",
        description="pixel-centre convention of the file's intrinsics: integer (VGGT; shifted by +0.5 on import) or half",
    )


_NDIM = {"depth": 3, "depth_conf": 3, "extrinsic": 3, "intrinsic": 3, "points": 4}
_POINTS_ALIAS = "world_points_from_depth"


def _drop_batch(name: str, arr: np.ndarray) -> np.ndarray:
    """Drop a trailing channel of 1 (depth maps) and a leading batch axis of 1."""
    if name in ("depth", "depth_conf") and arr.ndim in (4, 5) and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if arr.ndim == _NDIM[name] + 1 and arr.shape[0] == 1:
        arr = arr[0]
    return arr


def _views(inputs: Inputs) -> int | None:
    frames = inputs.get("frames")
    if frames is None:
        return None
    try:
        return int(frames.shape("images")[0])
    except Exception:
        return None


def _check(name: str, arr: np.ndarray, expected: tuple, where: Path, symbols: str) -> np.ndarray:
    ok = arr.ndim == len(expected) and all(e is None or e == s for e, s in zip(expected, arr.shape))
    if not ok:
        text = ",".join("?" if e is None else str(e) for e in expected)
        raise UserError(f"The geometry file {where}: array '{name}' has shape {list(arr.shape)}, expected [{symbols}] = [{text}].")
    if arr.dtype.kind not in "fiu":
        raise UserError(f"The geometry file {where}: array '{name}' has dtype {arr.dtype}, expected float.")
    arr = arr.astype(np.float32)
    if not np.all(np.isfinite(arr)):
        raise UserError(f"The geometry file {where}: array '{name}' holds non-finite values.")
    return arr


def load_geometry(path: Path, views: int | None, pixel_centers: str) -> dict[str, np.ndarray]:
    """The validated geometry arrays of an .npz in the project's conventions (float32)."""
    if not path.is_file():
        raise UserError(f"The geometry file {path} does not exist: set geometry.path to an .npz.")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise UserError(f"Cannot read {path} as .npz ({type(exc).__name__}: {exc}).") from None
    with data:
        arrays = {k: np.asarray(data[k]) for k in data.files if k in _NDIM or k == _POINTS_ALIAS}
    if "points" not in arrays and _POINTS_ALIAS in arrays:
        arrays["points"] = arrays.pop(_POINTS_ALIAS)
    arrays = {k: _drop_batch(k, a) for k, a in arrays.items() if k in _NDIM}
    for name in ("depth", "extrinsic", "intrinsic"):
        if name not in arrays:
            raise UserError(f"The geometry file {path} has no array '{name}' (it has: {', '.join(sorted(arrays)) or 'none'}).")
    depth = arrays["depth"]
    v = views if views is not None else (depth.shape[0] if depth.ndim >= 1 else None)
    depth = _check("depth", depth, (v, None, None), path, "V,h,w")
    h, w = depth.shape[1:]
    ext = arrays["extrinsic"]
    if ext.ndim == 3 and ext.shape[1:] == (4, 4):
        ext = ext[:, :3, :]
    ext = _check("extrinsic", ext, (v, 3, 4), path, "V,3,4")
    k = _check("intrinsic", arrays["intrinsic"], (v, 3, 3), path, "V,3,3").copy()
    if pixel_centers == "integer":
        k[:, 0, 2] += 0.5
        k[:, 1, 2] += 0.5
    out = {"depth": depth, "extrinsic": ext, "intrinsic": k}
    if "depth_conf" in arrays:
        out["depth_conf"] = _check("depth_conf", arrays["depth_conf"], (v, h, w), path, "V,h,w")
    else:
        out["depth_conf"] = np.ones_like(depth)
    if "points" in arrays:
        out["points"] = _check("points", arrays["points"], (v, h, w, 3), path, "V,h,w,3")
    else:
        from vggtface.geometry import unproject_depths

        out["points"] = unproject_depths(depth, k, ext).astype(np.float32)
    return out


class NpzGeometry(Plugin):
    """Cameras and depth maps read from an .npz (no model)."""

    stage: ClassVar[str] = "geometry"
    name: ClassVar[str] = "npz"
    version: ClassVar[str] = "1"
    Params = NpzGeometryParams
    location_params = ("path",)  # the npz enters the fingerprint by content (resources)
    summary: ClassVar[str] = "import depth, cameras (and points) from an .npz"
    licence: ClassVar[str | None] = None

    def availability(self, params: NpzGeometryParams) -> str | None:
        if not params.path:
            return "geometry=npz needs geometry.path, an .npz with depth, extrinsic and intrinsic arrays."
        if not Path(params.path).expanduser().is_file():
            return f"the geometry file {params.path} does not exist: set geometry.path to an .npz."
        return None

    def resources(self, params: NpzGeometryParams) -> dict[str, str]:
        from vggtface.identity import files_identity

        path = Path(params.path).expanduser()
        if not params.path or not path.is_file():
            return {"npz": "missing"}  # availability() stops the run with the reason
        return {"npz": files_identity([path])}

    def run(self, inputs: Inputs, params: NpzGeometryParams) -> Result:
        if not params.path:
            raise UserError("geometry=npz needs geometry.path, an .npz with depth, extrinsic and intrinsic arrays.")
        path = Path(params.path).expanduser()
        arrays = load_geometry(path, _views(inputs), params.pixel_centers)
        with np.load(path, allow_pickle=False) as data:
            names = set(data.files)
        points_from = "points" if "points" in names else _POINTS_ALIAS if _POINTS_ALIAS in names else "depth (unprojected)"
        attrs = {"source": str(path), "pixel_centers": params.pixel_centers, "points_from": points_from}
        return Result(arrays=arrays, attrs=attrs)
