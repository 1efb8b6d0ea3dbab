"""Phone-like camera paths around a face (OpenCV camera-from-world, +0.5 pixel centres).

A hand-held sweep: yaw spread evenly over +-``yaw_range`` degrees (narrower for fewer than five
views) with a few degrees of jitter, pitch a slow wave of about +-12 degrees plus jitter,
distance 0.5-0.9 m from the face centre, a small aim offset and roll. View 0 is the most
frontal one, the others follow in sweep order. Focal: ``FOCAL_518`` pixels at 518 px (a phone
tele/2x lens seen through the centre square crop, about 46 mm full-frame equivalent), scaled
with the image size; principal point at the image centre.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import look_at, rotation_from_vector

from .face import FaceFrame

FOCAL_518 = 1000.0
"""Focal length in pixels of a 518 x 518 view."""


def intrinsic_matrix(size: int, focal_518: float = FOCAL_518) -> np.ndarray:
    """K [3,3] (float64) of a centred square camera of ``size`` pixels (+0.5 centres)."""
    f = focal_518 * size / 518.0
    return np.array([[f, 0.0, size / 2.0], [0.0, f, size / 2.0], [0.0, 0.0, 1.0]])


def scale_intrinsic(k: np.ndarray, factor: float) -> np.ndarray:
    """The same camera seen at ``factor`` times the resolution (+0.5 centres: pixels scale as x*factor)."""
    out = np.array(k, dtype=np.float64)
    out[:2] *= factor
    return out


def phone_cameras(frame: FaceFrame, views: int, rng: np.random.Generator, yaw_range: float = 70.0,
                  distance: tuple[float, float] = (0.5, 0.9)) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Extrinsics [V,3,4] (float64, in the frame's coordinates, metres) and the sampled
    ``yaw``/``pitch``/``roll`` (degrees) and ``distance`` (metres) per view."""
    span = min(yaw_range, 20.0 * max(views - 1, 0))
    yaw = np.linspace(-span, span, views) if views > 1 else np.zeros(1)
    step = 2 * span / max(views - 1, 1)
    yaw = yaw + rng.normal(0.0, min(3.0, 0.15 * step) if views > 1 else 0.0, views)
    phase = rng.uniform(0, 2 * np.pi)
    pitch = 12.0 * np.sin(np.linspace(0, 2 * np.pi, views, endpoint=False) + phase) + rng.normal(0, 3.0, views)
    lo, hi = distance
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    dist = mid + half * 0.8 * np.sin(np.linspace(0, np.pi, views) * 1.5 + rng.uniform(0, 2 * np.pi))
    dist = np.clip(dist + rng.normal(0, 0.03, views), lo, hi)
    roll = rng.normal(0.0, 3.0, views)
    aim = rng.normal(0.0, 0.006, (views, 3))
    order = np.roll(np.arange(views), -int(np.argmin(np.abs(yaw))))
    yaw, pitch, dist, roll, aim = yaw[order], pitch[order], dist[order], roll[order], aim[order]

    ext = np.zeros((views, 3, 4))
    for i in range(views):
        a, b = np.deg2rad(yaw[i]), np.deg2rad(pitch[i])
        direction = np.cos(b) * (np.cos(a) * frame.front + np.sin(a) * frame.right) + np.sin(b) * frame.up
        center = frame.center + dist[i] * direction
        target = frame.center + aim[i]
        up = rotation_from_vector(direction / np.linalg.norm(direction) * np.deg2rad(roll[i])) @ frame.up
        ext[i] = look_at(center, target, up=up)
    return ext, {"yaw": yaw, "pitch": pitch, "roll": roll, "distance": dist}


def rebase(extrinsics: np.ndarray, points: np.ndarray, reference: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Express cameras and points in the frame of view ``reference`` (its extrinsic becomes [I|0])."""
    e = np.asarray(extrinsics, dtype=np.float64)
    r0, t0 = e[reference, :, :3], e[reference, :, 3]
    pts = np.asarray(points, dtype=np.float64) @ r0.T + t0
    r = e[:, :, :3] @ r0.T
    t = e[:, :, 3] - np.einsum("vij,j->vi", r, t0)
    out = np.concatenate([r, t[..., None]], axis=2)
    out[reference] = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)
    return out, pts
