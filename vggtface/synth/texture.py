"""Views of a synthetic capture painted with a known texture (ground truth for texture baking).

The texture follows the baking convention (``vggtface.plugins.texture.bake``): texel (col, row)
of a T x T image holds UV ((col + 0.5) / T, (row + 0.5) / T). Views are unlit (the colour seen is
the texture's, times an optional per-view exposure gain), so a baked texture can be compared to
the truth texel by texel.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import to_camera
from vggtface.raster import rasterize

from .capture import SyntheticCapture


def pattern_texture(size: int = 512, seed: int = 0) -> np.ndarray:
    """A test texture u8 [size,size,3]: smooth colour gradients, a 16 x 16 checker of +-10 %
    and a few soft blobs (structure at several scales, no aliasing at the renders' density)."""
    rng = np.random.default_rng(seed)
    t = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(t, t)
    base = np.stack([0.55 + 0.3 * u, 0.35 + 0.4 * v, 0.45 + 0.25 * np.sin(2 * np.pi * (u + v))], axis=-1)
    checker = ((np.floor(u * 16) + np.floor(v * 16)) % 2)[..., None]
    img = base * (0.9 + 0.2 * checker)
    for _ in range(6):
        cu, cv, r = rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), rng.uniform(0.03, 0.08)
        blob = np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * r * r))[..., None]
        img = img * (1 - 0.5 * blob) + 0.5 * blob * rng.uniform(0.1, 0.9, 3)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup: colours f8 [...,3] of u8 ``texture`` [T,T,3] at UVs [...,2]."""
    tex = np.asarray(texture, dtype=np.float64)
    th, tw = tex.shape[:2]
    x = np.clip(uv[..., 0] * tw - 0.5, 0, tw - 1.000001)
    y = np.clip(uv[..., 1] * th - 0.5, 0, th - 1.000001)
    x0, y0 = x.astype(np.int64), y.astype(np.int64)
    ax, ay = (x - x0)[..., None], (y - y0)[..., None]
    x1, y1 = np.minimum(x0 + 1, tw - 1), np.minimum(y0 + 1, th - 1)
    top = tex[y0, x0] * (1 - ax) + tex[y0, x1] * ax
    bot = tex[y1, x0] * (1 - ax) + tex[y1, x1] * ax
    return top * (1 - ay) + bot * ay


def render_textured(capture: SyntheticCapture, texture: np.ndarray, gains: np.ndarray | None = None,
                    background: int = 40) -> np.ndarray:
    """Views u8 [V,size,size,3] of the capture's ground-truth mesh painted with ``texture`` (no
    lighting), each view's colours times ``gains`` [V] or [V,3] (exposure; default 1), a flat
    grey ``background``. Same cameras and pixel convention as the capture."""
    n = capture.views
    s = capture.size
    g = (
        np.ones((n, 3))
        if gains is None
        else np.broadcast_to(np.asarray(gains, dtype=np.float64).reshape(n, -1), (n, 3))
    )
    out = np.full((n, s, s, 3), background, dtype=np.uint8)
    for i in range(n):
        xc = to_camera(capture.vertices_gt, capture.extrinsic[i])
        r = rasterize(xc, capture.faces, capture.intrinsic[i], s, s)
        uv = r.interpolate(capture.faces, capture.uvs)
        col = sample_texture(texture, uv[r.covered]) * g[i]
        out[i][r.covered] = np.clip(np.rint(col), 0, 255).astype(np.uint8)
    return out
