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
from vggtface.geometry import unproject_depths
from vggtface.identity import files_identity
from vggtface.plugin import Inputs, Params, Plugin, Result


class NpzGeometryParams(Params):
    path: str = Field(
        default="", description=".npz with depth [V,h,w], extrinsic [V,3,4], intrinsic [V,3,3] (+ points, depth_conf)"
    )
    pixel_centers: Literal["integer", "half"] = Field(
        default="integer",
        description="pixel-centre convention of the file's intrinsics: integer (VGGT; shifted by +0.5 on import) or "
            "half",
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


_PIXEL_ARRAYS = ("depth", "depth_conf", "points")  # non-finite pixels are masked, not fatal


def _check(name: str, arr: np.ndarray, expected: tuple, where: Path, symbols: str) -> np.ndarray:
    ok = arr.ndim == len(expected) and all(e is None or e == s for e, s in zip(expected, arr.shape))
    if not ok:
        text = ",".join("?" if e is None else str(e) for e in expected)
        raise UserError(
            f"The geometry file {where}: array '{name}' has shape {list(arr.shape)}, expected [{symbols}] = [{text}]."
        )
    if arr.dtype.kind not in "fiu":
        raise UserError(f"The geometry file {where}: array '{name}' has dtype {arr.dtype}, expected float.")
    arr = arr.astype(np.float32, copy=False)  # arrays fresh from np.load: ours to mask in place
    if name not in _PIXEL_ARRAYS and not np.all(np.isfinite(arr)):
        raise UserError(f"The geometry file {where}: array '{name}' holds non-finite values.")
    return arr


def _check_cameras(ext: np.ndarray, k: np.ndarray, where: Path) -> None:
    """Rigid camera-from-world poses (orthonormal rotation, det +1) and positive focal lengths."""
    r = ext[:, :, :3].astype(np.float64)
    err = np.abs(np.einsum("vji,vjk->vik", r, r) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad = np.flatnonzero((err > 1e-2) | (np.abs(det - 1.0) > 1e-2))
    if bad.size:
        i = int(bad[0])
        raise UserError(
            f"The geometry file {where}: extrinsic of view {i} is no rotation (R^T R differs from I by {err[i]:.3g}, "
            f"det {det[i]:.3g}; "
            f"{bad.size} of {len(r)} views); give OpenCV camera-from-world [R|t] poses."
        )
    f = np.stack([k[:, 0, 0], k[:, 1, 1]], 1)
    badk = np.flatnonzero(~(f > 0).all(1))
    if badk.size:
        raise UserError(
            f"The geometry file {where}: intrinsic of view {int(badk[0])} has focal lengths {f[badk[0]].tolist()}; "
            "they must be positive pixels."
        )


BASELINE = 1e-3
"""The smallest spread of the camera centres, as a fraction of the median depth, that can triangulate."""


def _check_baseline(ext: np.ndarray, depth: np.ndarray, where: Path) -> None:
    """Cameras that all stand at one point (identical poses, or rotations about one centre)
    cannot triangulate a track: refuse them at import instead of failing in the solve."""
    r, t = ext[:, :, :3].astype(np.float64), ext[:, :, 3].astype(np.float64)
    centres = -np.einsum("vji,vj->vi", r, t)  # C = -R^T t
    spread = float(np.linalg.norm(centres - centres[0], axis=1).max()) if len(centres) else 0.0
    valid = depth[depth > 0]  # masked pixels are 0
    scale = float(np.median(valid)) if valid.size else 1.0
    if len(centres) >= 2 and spread <= BASELINE * scale:
        same = np.allclose(ext, ext[0], atol=1e-6)
        n = len(ext)
        what = f"all {n} cameras are identical" if same else f"all {n} camera centres coincide (rotation only)"
        raise UserError(
            f"The geometry file {where}: {what} (largest distance between centres {spread:.3g}, "
            f"median depth {scale:.3g}), "
            "so no view has a baseline to triangulate from; give the per-view poses of the capture."
        )


def _mask_invalid(out: dict[str, np.ndarray], where: Path) -> str | None:
    """Zero depth, confidence and point of every pixel with a non-finite value (in place); a
    view left with no valid pixel, or any negative depth, stops with a UserError. Returns the
    note for the user, or None when every pixel was finite."""
    depth = out["depth"]
    bad = ~np.isfinite(depth) | ~np.isfinite(out["depth_conf"])
    if "points" in out:
        bad |= ~np.isfinite(out["points"]).all(-1)
    negative = np.flatnonzero((np.where(bad, 0.0, depth) < 0).reshape(len(depth), -1).any(1))
    if negative.size:
        count = int((np.where(bad, 0.0, depth) < 0).sum())
        raise UserError(
            f"The geometry file {where}: array 'depth' holds {count} negative values (first in view "
            f"{int(negative[0])}); "
            "depths are distances along the optical axis, at least 0."
        )
    if not bad.any():
        return None
    per_view = bad.reshape(len(depth), -1).sum(1)
    pixels = depth[0].size
    dead = np.flatnonzero(per_view == pixels)
    if dead.size:
        raise UserError(
            f"The geometry file {where}: view {int(dead[0])} has no finite depth at all; remove that view or fix the "
            "file."
        )
    depth[bad] = 0.0
    out["depth_conf"][bad] = 0.0
    if "points" in out:
        out["points"][bad] = 0.0
    worst = int(per_view.argmax())
    return (
        f"geometry=npz: {int(bad.sum())} non-finite pixels of {depth.size} in {where.name} masked "
        f"(depth and confidence 0; most in view {worst}: {int(per_view[worst])})"
    )


def load_geometry(
    path: Path, views: int | None, pixel_centers: str, notes: list[str] | None = None
) -> dict[str, np.ndarray]:
    """The validated geometry arrays of an .npz in the project's conventions (float32).

    Cameras must be rigid and depths non-negative (else a UserError); non-finite pixels are
    masked (depth, confidence and point 0) and counted in a line appended to ``notes``."""
    if not path.is_file():
        raise UserError(f"The geometry file {path} does not exist: set geometry.path to an .npz.")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise UserError(f"Cannot read {path} as .npz ({type(exc).__name__}: {exc}).") from None
    with data:
        try:
            arrays = {k: np.asarray(data[k]) for k in data.files if k in _NDIM or k == _POINTS_ALIAS}
        except ValueError as exc:  # object arrays need pickle, which is never loaded
            raise UserError(
                f"The geometry file {path} holds object arrays (saved from Python objects or ragged lists; {exc}); "
                "save depth, extrinsic and intrinsic as numeric arrays (np.savez with float arrays)."
            ) from None
        except Exception as exc:  # a damaged member of the zip
            raise UserError(f"Cannot read {path} as .npz ({type(exc).__name__}: {exc}).") from None
    if "points" not in arrays and _POINTS_ALIAS in arrays:
        arrays["points"] = arrays.pop(_POINTS_ALIAS)
    arrays = {k: _drop_batch(k, a) for k, a in arrays.items() if k in _NDIM}
    for name in ("depth", "extrinsic", "intrinsic"):
        if name not in arrays:
            raise UserError(
                f"The geometry file {path} has no array '{name}' (it has: {', '.join(sorted(arrays)) or 'none'})."
            )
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
    _check_cameras(ext, k, path)
    out = {"depth": depth, "extrinsic": ext, "intrinsic": k}
    if "depth_conf" in arrays:
        out["depth_conf"] = _check("depth_conf", arrays["depth_conf"], (v, h, w), path, "V,h,w")
    else:
        out["depth_conf"] = np.ones_like(depth)
    if "points" in arrays:
        out["points"] = _check("points", arrays["points"], (v, h, w, 3), path, "V,h,w,3")
    note = _mask_invalid(out, path)
    _check_baseline(ext, out["depth"], path)
    if "points" not in out:
        out["points"] = unproject_depths(out["depth"], k, ext)
    if note and notes is not None:
        notes.append(note)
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
        path = Path(params.path).expanduser()
        if not params.path or not path.is_file():
            return {"npz": "missing"}  # availability() stops the run with the reason
        return {"npz": files_identity([path])}

    def run(self, inputs: Inputs, params: NpzGeometryParams) -> Result:
        if not params.path:
            raise UserError("geometry=npz needs geometry.path, an .npz with depth, extrinsic and intrinsic arrays.")
        path = Path(params.path).expanduser()
        notes: list[str] = []
        arrays = load_geometry(path, _views(inputs), params.pixel_centers, notes)
        with np.load(path, allow_pickle=False) as data:
            names = set(data.files)
        points_from = (
            "points" if "points" in names else _POINTS_ALIAS if _POINTS_ALIAS in names else "depth (unprojected)"
        )
        attrs = {"source": str(path), "pixel_centers": params.pixel_centers, "points_from": points_from}
        if notes:
            attrs["warnings"] = notes
        unprojected = ("points",) if points_from == "depth (unprojected)" else ()  # by the store's own rule
        return Result(arrays=arrays, attrs=attrs, derived=unprojected)
