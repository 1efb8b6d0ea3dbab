"""Texture baking in the template's UV layout from posed views (numpy + OpenCV, CPU).

Conventions: texel (col, row) of a T x T texture holds UV ((col + 0.5) / T, (row + 0.5) / T),
i.e. row 0 is v = 0 (the template's layout, v growing downwards; glTF's convention; OBJ files
write v' = 1 - v). Cameras OpenCV camera-from-world with intrinsics at the images' resolution,
pixel centres at +0.5.

Per texel: its triangle and barycentrics in UV space (each triangle filled with OpenCV, the
barycentrics from the triangle's edge equations), hence its 3D point and, per view, its camera
point. Per view and vertex a weight w = max(cos, 0)^2 * (d_med / d)^2 (cos: between the vertex
normal and the direction to the camera; d: distance to the camera), times the face mask at the
projection. Visibility per texel and view: its depth against a z-buffer of the mesh itself
(front faces, ``zbuffer`` px on the long side) with a relative tolerance, and not within one
z-buffer pixel of a silhouette or a hole's rim (where a pixel mixes in what lies behind). Each triangle keeps its
``max_views`` best views; a texel blends the views whose weight is within ``band`` of its best
(weight w - (1 - band) w_max, so the blend is continuous where the best view changes: no seams),
after a per-view, per-channel gain that makes the views agree where they overlap (colour
balance). Texels no view sees (and the gutter outside the UV islands) are filled by pull-push
from their neighbours in UV space.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from vggtface.geometry import vertex_normals
from vggtface.raster import rasterize


@dataclass
class UVRaster:
    """Texels inside the UV layout: flat index [M], triangle [M], barycentrics f4 [M,3]."""

    size: int
    index: np.ndarray
    tri: np.ndarray
    bary: np.ndarray


@dataclass
class Bake:
    """texture u8 [T,T,3]; views u8 [T,T] (views blended per texel, 0 = filled); inside bool
    [T,T] (texel in the UV layout); gains f4 [V,3] (colour balance); stats (shares, seconds)."""

    texture: np.ndarray
    views: np.ndarray
    inside: np.ndarray
    gains: np.ndarray
    stats: dict = field(default_factory=dict)


def uv_raster(uvs: np.ndarray, faces: np.ndarray, size: int) -> UVRaster:
    """Triangle id and barycentrics of every texel whose centre lies in a UV triangle.

    Triangles are filled with ``cv2.fillConvexPoly`` (4 fractional bits, ids as int32 colours;
    a later triangle wins on shared edges); the barycentrics follow from the winning triangle's
    edge equations at the texel centre, clipped to the triangle."""
    import cv2

    uv = np.asarray(uvs, dtype=np.float64) * size
    f = np.asarray(faces, dtype=np.int64)
    img = np.full((size, size), -1, dtype=np.int32)
    pts = np.round((uv[f] - 0.5) * 16.0).astype(np.int32)  # pixel centre c + 0.5 -> integer c
    for i in range(len(f)):
        cv2.fillConvexPoly(img, pts[i], int(i), lineType=cv2.LINE_8, shift=4)
    index = np.flatnonzero(img.ravel() >= 0)
    tri = img.ravel()[index].astype(np.int64)
    cx = ((index % size) + 0.5).astype(np.float32)
    cy = ((index // size) + 0.5).astype(np.float32)
    t = uv[f]  # [F,3,2]
    x0, y0, x1, y1, x2, y2 = (t[:, k // 2, k % 2] for k in range(6))
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    inv = 1.0 / np.where(np.abs(area) > 1e-12, area, 1e-12)
    # b_k(p) = a_k x + c_k y + d_k for k = 1, 2 (b_0 = 1 - b_1 - b_2)
    coef = [
        ((y2 - y0) * inv, (x0 - x2) * inv, (x2 * y0 - x0 * y2) * inv),
        ((y0 - y1) * inv, (x1 - x0) * inv, (x0 * y1 - x1 * y0) * inv),
    ]
    bs = [
        ca.astype(np.float32)[tri] * cx + cc.astype(np.float32)[tri] * cy + cd.astype(np.float32)[tri]
        for ca, cc, cd in coef
    ]
    b = np.stack([1.0 - bs[0] - bs[1], bs[0], bs[1]], axis=1)
    b = np.maximum(b, 0.0)
    b /= np.maximum(b.sum(1, keepdims=True), 1e-12)
    return UVRaster(size, index.astype(np.int64), tri, b.astype(np.float32))


def remap_linear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear colours f4 [M,3] of one image u8 [H,W,3] at pixel coordinates (x, y) (+0.5
    centres; borders replicated), with ``cv2.remap``."""
    import cv2

    n = len(x)
    cols = 4096
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, dtype=np.float32)
    my = np.zeros(rows * cols, dtype=np.float32)
    mx[:n] = x - 0.5
    my[:n] = y - 0.5
    out = cv2.remap(
        image, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return out.reshape(-1, image.shape[2])[:n].astype(np.float32)


def pull_push(image: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill the texels of ``image`` u8 [T,T,C] where ``known`` bool [T,T] is false from their
    neighbours, in place: weighted 2x2 averages down to one texel (pull), then each level's
    holes take the coarser level's bilinear value (push). Known texels are left unchanged.
    (The first reduction is done on the u8 image, whose unknown texels must be 0.)"""
    import cv2

    h0, w0 = known.shape
    w = known.astype(np.uint8) * 255
    levels = []
    c, wt = image, w
    first = True
    while max(c.shape[:2]) > 1:
        hh, ww = c.shape[:2]
        if hh % 2 or ww % 2:
            c = np.pad(c, ((0, hh % 2), (0, ww % 2), (0, 0)))
            wt = np.pad(wt, ((0, hh % 2), (0, ww % 2)))
        size = (c.shape[1] // 2, c.shape[0] // 2)
        c = cv2.resize(c, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], -1)
        wt = cv2.resize(wt, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0])
        if first:
            c, wt = c.astype(np.float32), wt.astype(np.float32) / 255.0
            first = False
        levels.append((c, wt))
    c, wt = levels[-1]
    filled = c / np.maximum(wt, 1e-12)[..., None]
    for c, wt in reversed(levels[:-1]):
        up = cv2.resize(filled, (c.shape[1], c.shape[0]), interpolation=cv2.INTER_LINEAR).reshape(c.shape)
        a = np.minimum(wt, 1.0)[..., None]
        filled = c + (1.0 - a) * up  # c = a * own value (premultiplied)
    up = cv2.resize(
        filled,
        (image.shape[1] + image.shape[1] % 2, image.shape[0] + image.shape[0] % 2),
        interpolation=cv2.INTER_LINEAR,
    )
    up = cv2.convertScaleAbs(np.ascontiguousarray(up[:h0, :w0])).reshape(image.shape)
    cv2.copyTo(up, (~known).astype(np.uint8), image)
    return image


def zbuffers(
    cam: np.ndarray, faces: np.ndarray, intrinsic: np.ndarray, size_hw: tuple[int, int], zsize: int, front: np.ndarray
) -> tuple[np.ndarray, float]:
    """Depth maps f4 [V,zh,zw] of the front faces at ``zsize`` px on the long side, and the
    scale from image pixels to z-buffer pixels."""
    h, w = size_hw
    s = zsize / max(h, w)
    zh, zw = max(1, int(round(h * s))), max(1, int(round(w * s)))
    out = np.zeros((len(cam), zh, zw), dtype=np.float32)
    for i in range(len(cam)):
        k = intrinsic[i].copy()
        k[:2] *= s
        out[i] = rasterize(cam[i], faces[front[i]], k, zh, zw).depth
    return out, s


def bake_texture(
    vertices: np.ndarray,
    faces: np.ndarray,
    uvs: np.ndarray,
    images: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    masks: np.ndarray | None = None,
    *,
    size: int = 2048,
    max_views: int = 3,
    band: float = 0.3,
    zbuffer: int = 256,
    depth_tolerance: float = 0.01,
    mask_threshold: float = 0.5,
    balance: bool = True,
    fill: bool = True,
) -> Bake:
    """Bake a texture (see the module doc).

    vertices [N,3] and faces [F,3] (world), uvs [N,2] in [0,1]; images u8 [V,H,W,3];
    extrinsic [V,3,4]; intrinsic [V,3,3] at H x W; masks [V,hm,wm] in [0,1] over the same square
    crop (any resolution; ``None``: no mask). ``depth_tolerance`` is relative to the texel's
    depth."""
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    ext = np.asarray(extrinsic, dtype=np.float64)
    intr = np.asarray(intrinsic, dtype=np.float64)
    images = np.ascontiguousarray(images)
    nv, h, w = images.shape[0], images.shape[1], images.shape[2]
    uvr = uv_raster(uvs, f, size)
    timing["uv_raster"] = time.perf_counter() - t0

    # per-texel world point and normal (columns, float32)
    normals = vertex_normals(v, f)
    centres = -np.einsum("vji,vj->vi", ext[:, :, :3], ext[:, :, 3])
    to_cam = centres[:, None, :] - v[None]
    dist_v = np.linalg.norm(to_cam, axis=-1)
    cos_v = np.einsum("vnk,nk->vn", to_cam, normals) / np.maximum(dist_v, 1e-20)
    if np.sum(cos_v) < 0:  # winding points inwards
        cos_v, normals = -cos_v, -normals
    d_med = float(np.median(dist_v))
    cam = np.einsum("vij,nj->vni", ext[:, :, :3], v) + ext[:, None, :, 3]  # [V,N,3]
    fz = cam[:, :, 2][:, f].min(-1)  # [V,F]
    front = (cos_v[:, f].max(-1) > 0) & (fz > 0)
    zb, zs = zbuffers(cam, f, intr, (h, w), zbuffer, front)
    # not within a z-buffer pixel of a silhouette or a hole's rim: there the colour mixes in
    # whatever lies behind (background, the mouth's inside)
    import cv2

    inner = np.stack([cv2.erode((d > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0 for d in zb])
    timing["zbuffer"] = time.perf_counter() - t0 - sum(timing.values())

    tri, bary = uvr.tri, uvr.bary
    m = len(tri)
    cols_p: list[np.ndarray] = []  # texel points, x y z
    cols_n: list[np.ndarray] = []
    for c in range(3):
        cols_p.append(sum(bary[:, j] * v[:, c].astype(np.float32)[f[:, j]][tri] for j in range(3)))
        cols_n.append(sum(bary[:, j] * normals[:, c].astype(np.float32)[f[:, j]][tri] for j in range(3)))
    nlen = np.sqrt(cols_n[0] ** 2 + cols_n[1] ** 2 + cols_n[2] ** 2) + 1e-20
    cols_n = [cn / nlen for cn in cols_n]

    # best views per triangle (mean vertex weight of the front faces)
    wv = np.clip(cos_v, 0.0, 1.0) ** 2 * (d_med / np.maximum(dist_v, 1e-20)) ** 2  # [V,N]
    k_views = int(min(max_views, nv))
    fw = wv[:, f].mean(-1) * front  # [V,F]
    cand = np.argsort(-fw, axis=0)[:k_views].T  # [F,K]
    wts = np.zeros((m, k_views), dtype=np.float32)
    per_view: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # texels, flat slots, x, y
    zh, zw = zb.shape[1:]
    for i in range(nv):
        in_cand = cand == i
        has = in_cand.any(1)
        mi = np.flatnonzero(has[tri])
        if not len(mi):
            per_view.append((mi, mi, np.zeros(0, np.float32), np.zeros(0, np.float32)))
            continue
        ki = np.argmax(in_cand, axis=1)[tri[mi]]
        px, py, pz = (cp[mi] for cp in cols_p)
        r, tt = ext[i, :, :3].astype(np.float32), ext[i, :, 3].astype(np.float32)
        xc = r[0, 0] * px + r[0, 1] * py + r[0, 2] * pz + tt[0]
        yc = r[1, 0] * px + r[1, 1] * py + r[1, 2] * pz + tt[1]
        z = r[2, 0] * px + r[2, 1] * py + r[2, 2] * pz + tt[2]
        ok = z > 1e-9
        iz = 1.0 / np.where(ok, z, 1.0)
        kk = intr[i].astype(np.float32)
        x = kk[0, 0] * xc * iz + kk[0, 1] * yc * iz + kk[0, 2]
        y = kk[1, 1] * yc * iz + kk[1, 2]
        ok &= (x >= 0) & (x < w) & (y >= 0) & (y < h)
        zx = np.minimum(np.maximum(x * zs, 0).astype(np.int32), zw - 1)
        zy = np.minimum(np.maximum(y * zs, 0).astype(np.int32), zh - 1)
        zref = zb[i].ravel()[zy * zw + zx]
        ok &= (zref > 0) & (z <= zref * (1.0 + depth_tolerance)) & inner[i].ravel()[zy * zw + zx]
        if masks is not None:
            mh, mw = masks.shape[1:]
            mx = np.minimum(np.maximum(x * (mw / w), 0).astype(np.int32), mw - 1)
            my = np.minimum(np.maximum(y * (mh / h), 0).astype(np.int32), mh - 1)
            ok &= masks[i].ravel()[my * mw + mx] >= mask_threshold
        c = centres[i].astype(np.float32)
        dx, dy, dz = c[0] - px, c[1] - py, c[2] - pz
        dist = np.sqrt(dx * dx + dy * dy + dz * dz) + 1e-20
        cos = (dx * cols_n[0][mi] + dy * cols_n[1][mi] + dz * cols_n[2][mi]) / dist
        wk = np.maximum(cos, 0.0) ** 2 * (d_med / dist) ** 2
        fi = mi * k_views + ki  # flat (texel, slot) index
        wts.ravel()[fi] = np.where(ok, wk, 0.0)
        per_view.append((mi, fi, x, y))
    timing["weights"] = time.perf_counter() - t0 - sum(timing.values())

    # blend in a band around the best view: w - (1 - band) w_max, clipped at 0
    wmax = wts.max(1, keepdims=True)
    blend = np.maximum(wts - (1.0 - band) * wmax, 0.0)
    seen = wmax[:, 0] > 0
    total = blend.sum(1)
    blend /= np.maximum(total, 1e-30)[:, None]
    gains = np.ones((nv, 3), dtype=np.float64)
    if balance and nv > 1:
        # colour balance on a sample of the overlap: gain_i * colour_i should match the blend
        overlap = np.zeros(m, dtype=bool)
        overlap[np.flatnonzero((blend > 0).sum(1) >= 2)[::8]] = True  # an eighth of the overlap is plenty
        samples = []
        flat_blend = blend.ravel()
        for i, (mi, fi, x, y) in enumerate(per_view):
            sel = np.flatnonzero(overlap[mi] & (flat_blend[fi] > 0)) if len(mi) else mi
            samples.append((mi[sel], flat_blend[fi[sel]], remap_linear(images[i], x[sel], y[sel])))
        for _ in range(3):
            ref = np.zeros((m, 3), dtype=np.float32)
            for i, (ms, bs, cs) in enumerate(samples):
                ref[ms] += bs[:, None] * cs * gains[i].astype(np.float32)
            num, den = np.zeros((nv, 3)), np.zeros((nv, 3))
            for i, (ms, bs, cs) in enumerate(samples):
                num[i] = (bs[:, None] * ref[ms]).sum(0)
                den[i] = (bs[:, None] * cs * gains[i]).sum(0)
            used = den.min(1) > 1e-6
            gains[used] *= num[used] / den[used]
            if used.any():
                gains /= np.exp(np.mean(np.log(np.maximum(gains[used], 1e-6)), axis=0))
    colour = np.zeros((m, 3), dtype=np.float32)
    flat_blend = blend.ravel()
    for i, (mi, fi, x, y) in enumerate(per_view):
        if not len(mi):
            continue
        bw = flat_blend[fi]
        sel = np.flatnonzero(bw > 0)
        colour[mi[sel]] += (
            (bw[sel] * 1.0)[:, None] * remap_linear(images[i], x[sel], y[sel]) * gains[i].astype(np.float32)
        )
    timing["blend"] = time.perf_counter() - t0 - sum(timing.values())

    texture = np.zeros((size * size, 3), dtype=np.uint8)
    texture[uvr.index[seen]] = np.minimum(np.rint(colour[seen]), 255).astype(np.uint8)
    texture = texture.reshape(size, size, 3)
    if fill and seen.any():
        known = np.zeros(size * size, dtype=bool)
        known[uvr.index[seen]] = True
        pull_push(texture, known.reshape(size, size))
    nviews = np.zeros(size * size, dtype=np.uint8)
    nviews[uvr.index] = (blend > 0).sum(1).astype(np.uint8)
    inside = np.zeros(size * size, dtype=bool)
    inside[uvr.index] = True
    timing["fill"] = time.perf_counter() - t0 - sum(timing.values())
    stats = {
        "texels_inside": int(m),
        "seen_share": float(seen.mean()) if m else 0.0,
        "filled_share": float((~seen).mean()) if m and fill else 0.0,
        "views_per_seen_texel": float((blend[seen] > 0).sum(1).mean()) if seen.any() else 0.0,
        "seconds": {k: round(val, 4) for k, val in timing.items()},
    }
    return Bake(texture, nviews.reshape(size, size), inside.reshape(size, size), gains.astype(np.float32), stats)
