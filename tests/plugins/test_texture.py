"""The texture stage: baking against a known texture, and the stage's files.

The synthetic capture is rendered with a known texture (vggtface.synth.texture: unlit, a
different exposure per view); baking it with the true cameras and mesh must give the texture
back on the texels some view sees (PSNR), fill the others from their neighbours, and undo the
exposures (colour balance)."""

from __future__ import annotations


import numpy as np
import pytest

from vggtface.demo import load_template_arrays
from vggtface.plugins.texture.bake import bake_texture, pull_push, uv_raster
from vggtface.synth import make_capture
from vggtface.synth.texture import pattern_texture, render_textured

SIZE = 256  # texture and capture sizes kept small: the whole module runs in a few seconds


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    d = a.astype(np.float64) - b.astype(np.float64)
    return float(10 * np.log10(255.0**2 / max(np.mean(d * d), 1e-12)))


@pytest.fixture(scope="module")
def capture():
    arrays = load_template_arrays({"plugin": "procedural", "spacing": 0.006})
    regions = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("regions/")}
    cap = make_capture(
        arrays["vertices"], arrays["faces"], arrays["uvs"], views=6, seed=3, size=256, uv_size=32, regions=regions
    )
    truth = pattern_texture(SIZE, seed=2)
    gains = np.array([1.0, 1.12, 0.88, 1.08, 0.93, 1.05])
    images = render_textured(cap, truth, gains)
    return cap, truth, gains, images


def _bake(cap, images, **kw):
    return bake_texture(
        cap.vertices_gt,
        cap.faces,
        cap.uvs,
        images,
        cap.extrinsic,
        cap.intrinsic,
        cap.mask.astype(np.float32),
        size=SIZE,
        **kw,
    )


def test_bake_recovers_a_known_texture_and_fills_the_unseen(capture):
    cap, truth, gains, images = capture
    bake = _bake(cap, images)
    seen = bake.views > 0
    unseen = bake.inside & ~seen
    assert bake.inside.mean() > 0.3 and seen[bake.inside].mean() > 0.9
    assert psnr(bake.texture[seen], truth[seen]) > 30.0  # dB, on every texel a view sees
    assert unseen.sum() > 0 and bake.stats["filled_share"] == pytest.approx(unseen.sum() / bake.inside.sum())
    # filled from the neighbours: close to the truth (a smooth texture), far from black
    assert psnr(bake.texture[unseen], truth[unseen]) > 20.0
    # colour balance: the gains undo the exposures (up to a common factor)
    est = 1.0 / bake.gains[:, 1]
    est, true = est / np.exp(np.log(est).mean()), gains / np.exp(np.log(gains).mean())
    assert np.abs(est - true).max() < 0.03
    unbalanced = _bake(cap, images, balance=False)
    assert psnr(bake.texture[seen], truth[seen]) > psnr(unbalanced.texture[seen], truth[seen]) + 1.0


def test_an_occluded_view_does_not_paint_the_surface_behind(capture):
    cap, truth, _, images = capture
    # paint one view's pixels red: only the surface it sees may turn red, never what it hides
    red = images.copy()
    red[1] = [255, 0, 0]
    bake = _bake(cap, red, band=1.0, max_views=6, balance=False, fill=False)
    ref = _bake(cap, images, band=1.0, max_views=6, balance=False, fill=False)
    changed = np.abs(bake.texture.astype(int) - ref.texture.astype(int)).sum(-1) > 30
    # the texels view 1 sees: rasterise the capture's truth in view 1 and look them up in UV
    from vggtface.geometry import to_camera
    from vggtface.raster import rasterize

    r = rasterize(to_camera(cap.vertices_gt, cap.extrinsic[1]), cap.faces, cap.intrinsic[1], 256, 256)
    uv = r.interpolate(cap.faces, cap.uvs)[r.covered & cap.mask[1]]
    seen1 = np.zeros((SIZE, SIZE), bool)
    cols = np.clip((uv * SIZE).astype(int), 0, SIZE - 1)
    seen1[cols[:, 1], cols[:, 0]] = True
    from scipy.ndimage import binary_dilation

    assert changed.sum() > 100
    assert (changed & ~binary_dilation(seen1, iterations=3)).sum() < 0.01 * changed.sum()


def test_uv_raster_covers_the_layout_once_with_valid_barycentrics():
    uvs = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9], [0.9, 0.9]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    r = uv_raster(uvs, faces, 64)
    assert len(np.unique(r.index)) == len(r.index)
    # the square [0.1, 0.9]^2 at 64 texels: centres 6.5 .. 57.5 -> 52 x 52 texels (+ the edge rows)
    assert 52 * 52 <= len(r.index) <= 54 * 54
    assert np.allclose(r.bary.sum(1), 1.0, atol=1e-5) and r.bary.min() >= 0
    # barycentrics reproduce the texel centre
    centre = np.stack([(r.index % 64) + 0.5, (r.index // 64) + 0.5], 1) / 64
    back = np.einsum("mj,mjc->mc", r.bary, uvs[faces[r.tri]])
    assert np.abs(back - centre).max() < 1.5 / 64


def test_pull_push_keeps_known_texels_and_fills_holes_from_neighbours():
    img = np.zeros((32, 32, 3), np.uint8)
    known = np.zeros((32, 32), bool)
    known[:, :16] = True
    img[:, :16] = [200, 100, 50]
    out = pull_push(img.copy(), known)
    assert (out[:, :16] == [200, 100, 50]).all()
    assert np.abs(out[:, 16:].astype(int) - [200, 100, 50]).max() <= 1


def test_the_size_is_capped_for_small_frames():
    from vggtface.plugins.texture.plugin import effective_size

    assert effective_size(2048, 4.0, 518) == 2048  # 518 px crops: the full default
    assert effective_size(2048, 4.0, 1024) == 2048
    assert effective_size(2048, 4.0, 128) == 512  # 128 px crops: 512 texels
    assert effective_size(2048, 0.0, 64) == 2048  # no cap
    assert effective_size(256, 4.0, 518) == 256  # a smaller size is kept
