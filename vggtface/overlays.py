"""Pictures that explain a reconstruction: solve overlays, face-range depth maps with a colour
bar, and renders of the mesh coloured by a per-vertex value (``vggtface inspect WS --export``,
``vggtface report``).

- :func:`solve_overlay`: a frame (at the backbone resolution) with the solved mesh's wireframe
  (front faces), the kept tracks (green) and the rejected ones (red: visible, not used by the
  solve), and each track's residual vector from the track to the projection of its solved vertex,
  scaled (yellow for kept tracks, orange for rejected), with a legend.
- :func:`face_depth`: a depth map coloured over the range of the face pixels (the uv stage's
  mask, 1st-99th percentile), the rest dimmed, with a colour bar in the depth's units.
- :func:`render_values`: the mesh from several yaw angles (the project's numpy z-buffer
  rasteriser, vggtface.raster; headlight Lambert shading) coloured by a per-vertex value,
  with a colour bar.

Pixel convention as everywhere: x right, y down, centres at +0.5. All outputs u8 RGB.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import look_at, project_views, to_camera, vertex_normals
from vggtface.imaging import colormap, resize_rgb
from vggtface.raster import rasterize

KEPT = (40, 220, 60)
REJECTED = (235, 40, 40)
RES_KEPT = (255, 230, 0)
RES_REJECTED = (255, 140, 0)
WIRE = (235, 235, 255)


def _font(size: int = 12):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _fmt(x: float) -> str:
    a = abs(x)
    if a != 0 and (a < 1e-2 or a >= 1e4):
        return f"{x:.2e}"
    return f"{x:.3g}"


def colorbar(height: int, lo: float, hi: float, label: str, width: int = 64, ticks: int = 5) -> np.ndarray:
    """A vertical viridis colour bar u8 [height, width, 3] (``hi`` on top) with tick values and
    ``label`` (units) on a white background."""
    from PIL import Image, ImageDraw

    bar = np.full((height, width, 3), 255, np.uint8)
    top, bottom = 16, max(17, height - 8)
    t = np.linspace(1.0, 0.0, bottom - top)
    bar[top:bottom, 4:16] = colormap(t)[:, None, :]
    img = Image.fromarray(bar)
    draw = ImageDraw.Draw(img)
    font = _font(11)
    draw.text((2, 1), label, fill=(0, 0, 0), font=font)
    for k in range(ticks):
        f = k / (ticks - 1)
        y = int(round(bottom - 1 - f * (bottom - top - 1)))
        draw.line((16, y, 19, y), fill=(0, 0, 0))
        draw.text((21, y - 6), _fmt(lo + f * (hi - lo)), fill=(0, 0, 0), font=font)
    return np.asarray(img)


def with_colorbar(image: np.ndarray, lo: float, hi: float, label: str) -> np.ndarray:
    """``image`` with a colour bar of its range appended on the right."""
    return np.concatenate([image, colorbar(image.shape[0], lo, hi, label)], axis=1)


def face_range(values: np.ndarray, valid: np.ndarray, lo_pct: float = 1.0, hi_pct: float = 99.0) -> tuple[float, float]:
    """Percentile range of ``values[valid]``; (0, 1) when empty, widened when flat."""
    v = np.asarray(values, dtype=np.float64)[np.asarray(valid, bool)]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(v, [lo_pct, hi_pct])
    if not hi > lo:
        hi = lo + max(abs(lo) * 1e-3, 1e-9)
    return float(lo), float(hi)


def face_depth(depth: np.ndarray, face: np.ndarray, units: str = "depth", size: int | None = None) -> np.ndarray:
    """A depth map [h,w] coloured over the face pixels' range (``face`` bool [h,w]; all valid
    pixels when it holds none), other valid pixels dimmed to 35 %, invalid black; with a colour
    bar. ``size``: first resample (nearest) to at most this many pixels on the long side."""
    depth = np.asarray(depth)
    if size is not None and max(depth.shape) > size:
        h, w = depth.shape
        rows = np.arange(round(h * size / max(h, w))) * h // round(h * size / max(h, w))
        cols = np.arange(round(w * size / max(h, w))) * w // round(w * size / max(h, w))
        depth, face = depth[rows][:, cols], np.asarray(face)[rows][:, cols]
    valid = np.isfinite(depth) & (depth > 0)
    face = np.asarray(face, bool) & valid
    if not face.any():
        face = valid
    lo, hi = face_range(depth, face)
    rgb = colormap((np.nan_to_num(depth) - lo) / (hi - lo)).astype(np.float64)
    rgb[~face] *= 0.35
    rgb[~valid] = 0
    return with_colorbar(np.rint(rgb).astype(np.uint8), lo, hi, units)


def _front_faces(points: np.ndarray, faces: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """bool [F]: faces turned towards the camera; the mesh's orientation is taken as the one
    that makes most faces in front of the camera face it."""
    cam = to_camera(points, extrinsic)
    tri = cam[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    d = np.einsum("fc,fc->f", n, tri.mean(1))
    return d < 0 if np.sum(d < 0) >= np.sum(d > 0) else d > 0


def solve_overlay(frame: np.ndarray, points: np.ndarray, faces: np.ndarray, extrinsic: np.ndarray,
                  intrinsic: np.ndarray, tracks: np.ndarray, visible: np.ndarray, inliers: np.ndarray,
                  size_hw: tuple[int, int], residual_scale: float = 5.0, max_kept: int = 800,
                  upscale: int | None = None, legend: bool = True) -> np.ndarray:
    """One view's overlay (see the module doc), drawn at ``upscale`` x the backbone resolution
    ``size_hw`` (default: about 1000 px wide) where tracks, intrinsic and residuals live. tracks
    [N,2], visible and inliers bool [N] of this view; points [N,3] solved; faces [F,3]. Every
    rejected track is drawn, at most ``max_kept`` kept ones (evenly spaced; the legend says)."""
    import cv2

    h, w = size_hw
    up = int(upscale or max(1, round(1000 / max(w, 1))))
    base = resize_rgb(frame, w * up, h * up).astype(np.uint8)
    px, z = project_views(points, intrinsic[None], extrinsic[None])
    px, z = px[0], z[0]
    shift = 4

    def fixed(xy: np.ndarray) -> np.ndarray:  # pixel coords (+0.5 centres) at the backbone size -> cv2 fixed point
        return np.round((xy * up - 0.5) * (1 << shift)).astype(np.int32)

    wire = base.copy()
    front = _front_faces(points, faces, extrinsic) & np.all(z[faces] > 0, axis=1)
    cv2.polylines(wire, list(fixed(px[faces[front]])), True, WIRE, 1, cv2.LINE_AA, shift)
    out = cv2.addWeighted(base, 0.45, wire, 0.55, 0.0)
    kept = visible & inliers
    rejected = visible & ~inliers
    ok = (z > 0) & np.all(np.isfinite(tracks), axis=1)
    kept_idx = np.flatnonzero(kept & ok)
    step = max(1, int(np.ceil(len(kept_idx) / max_kept)))
    groups = ((kept_idx[::step], RES_KEPT, KEPT), (np.flatnonzero(rejected & ok), RES_REJECTED, REJECTED))
    for idx, line_col, dot_col in groups:
        q = tracks[idx]
        a = fixed(q)
        b = fixed(q + residual_scale * (px[idx] - q))
        for (x0, y0), (x1, y1) in zip(a, b):
            cv2.line(out, (int(x0), int(y0)), (int(x1), int(y1)), line_col, 1, cv2.LINE_AA, shift)
        for x0, y0 in a:
            cv2.circle(out, (int(x0), int(y0)), int(1.5 * (1 << shift)), dot_col, -1, cv2.LINE_AA, shift)
    shown = f", 1 in {step} shown" if step > 1 else ""
    if not legend:
        return out
    return _legend(
        out,
        [
            (KEPT, f"kept track ({int(kept.sum())}{shown})", "dot"),
            (REJECTED, f"rejected track ({int(rejected.sum())})", "dot"),
            (RES_KEPT, f"residual x{residual_scale:g}, kept (track -> projection)", "line"),
            (RES_REJECTED, f"residual x{residual_scale:g}, rejected", "line"),
            (WIRE, "solved mesh (front faces)", "line"),
        ],
        scale=up,
    )


def _legend(image: np.ndarray, items: list[tuple[tuple[int, int, int], str, str]], scale: int = 1) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.fromarray(image)
    draw = ImageDraw.Draw(img, "RGBA")
    font = _font(11 * scale)
    lh = 14 * scale
    width = max(draw.textlength(t, font=font) for _, t, _ in items) + 26 * scale
    draw.rectangle((2, 2, 2 + width, 6 * scale + lh * len(items)), fill=(0, 0, 0, 170))
    for k, (col, text, kind) in enumerate(items):
        y = 6 * scale + lh * k
        if kind == "dot":
            draw.ellipse((8 * scale, y + 2 * scale, 14 * scale, y + 8 * scale), fill=col)
        else:
            draw.line((5 * scale, y + 5 * scale, 17 * scale, y + 5 * scale), fill=col, width=2 * scale)
        draw.text((22 * scale, y - scale), text, fill=(255, 255, 255), font=font)
    return np.asarray(img)


def orbit_cameras(
    points: np.ndarray,
    yaws_deg: tuple[float, ...],
    size: int,
    forward: np.ndarray | None = None,
    up: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Extrinsics [K,3,4] and intrinsic [3,3] of cameras around ``points`` (world = view 0: the
    face looks along -z, image up is -y), at the yaw angles given, framing the points."""
    p = np.asarray(points, np.float64)
    c = 0.5 * (p.min(0) + p.max(0))
    r = float(np.max(np.linalg.norm(p - c, axis=1))) or 1.0
    forward = (
        np.array([0.0, 0.0, -1.0]) if forward is None else np.asarray(forward, np.float64)
    )  # from the face to camera 0
    up = np.array([0.0, -1.0, 0.0]) if up is None else np.asarray(up, np.float64)
    f = 1.2 * size
    dist = f * r / (0.45 * size)
    exts = []
    for yaw in yaws_deg:
        a = np.deg2rad(yaw)
        side = np.cross(up, forward)
        d = np.cos(a) * forward + np.sin(a) * side
        exts.append(look_at(c + dist * d, c, up))
    k = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    return np.stack(exts), k


def render_values(
    points: np.ndarray,
    faces: np.ndarray,
    values: np.ndarray,
    lo: float,
    hi: float,
    label: str,
    yaws_deg: tuple[float, ...] = (-50.0, 0.0, 50.0),
    size: int = 320,
    reverse: bool = False,
) -> np.ndarray:
    """The mesh from each yaw angle side by side, coloured by per-vertex ``values`` mapped from
    ``lo`` (dark) to ``hi`` (yellow) (``reverse``: the other way), shaded by a headlight, on a
    white background; a colour bar on the right."""
    p = np.asarray(points, np.float64)
    f = np.asarray(faces, np.int64)
    vals = np.asarray(values, np.float64).reshape(-1, 1)
    normals = vertex_normals(p, f)
    exts, k = orbit_cameras(p, yaws_deg, size)
    tiles = []
    for ext in exts:
        cam = to_camera(p, ext)
        r = rasterize(cam, f, k, size, size)
        val = r.interpolate(f, vals)[..., 0]
        n = r.interpolate(f, normals @ ext[:, :3].T)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        ys, xs = np.mgrid[0:size, 0:size] + 0.5
        rays = np.stack([(xs - k[0, 2]) / k[0, 0], (ys - k[1, 2]) / k[1, 1], np.ones_like(xs)], -1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        shade = 0.35 + 0.65 * np.abs(np.einsum("hwc,hwc->hw", n, rays))
        t = (val - lo) / (hi - lo) if hi > lo else np.zeros_like(val)
        rgb = colormap(1.0 - t if reverse else t).astype(np.float64) * shade[..., None]
        img = np.full((size, size, 3), 255.0)
        img[r.covered] = rgb[r.covered]
        tiles.append(np.rint(img).astype(np.uint8))
    row = np.concatenate(tiles, axis=1)
    if reverse:
        bar = colorbar(size, hi, lo, label)
        return np.concatenate([row, bar], axis=1)
    return with_colorbar(row, lo, hi, label)
