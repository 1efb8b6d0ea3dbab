"""Observation models of the oracle plugins: exact at `none`, VGGT-like and Pixel3DMM-like above."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface.geometry import project_views, umeyama, apply_similarity, unproject_depth
from vggtface.plugin import Result
from vggtface.synth import geometry_observation, make_capture, uv_observation
from vggtface.synth.shapes import half_ellipsoid


@pytest.fixture(scope="module")
def cap():
    v, f, uv = half_ellipsoid(rows=25, cols=21)
    return make_capture(v, f, uv, views=8, size=160, uv_size=150, seed=1)


class _Frames:
    def __init__(self, views: int):
        self.views = views
        self.attrs = {}

    def shape(self, name):
        return (self.views, 160, 160, 3)


def _ideal_tracks(c):
    """GT projections of the vertices each view really sees (what perfect UV tracks give)."""
    px, z = project_views(c.vertices_gt, c.intrinsic, c.extrinsic)
    ix = np.clip(np.floor(px).astype(int), 0, c.size - 1)
    vi = np.arange(c.views)[:, None]
    vis = (np.abs(c.depth[vi, ix[..., 1], ix[..., 0]] - z) < 1e-3) & c.mask[vi, ix[..., 1], ix[..., 0]]
    return px, ix, vis


def _fuse(c, obs):
    px, ix, vis = _ideal_tracks(c)
    vi = np.arange(c.views)[:, None]
    pts = obs["points"][vi, ix[..., 1], ix[..., 0]].astype(np.float64)
    fused = (pts * vis[..., None]).sum(0) / np.maximum(vis.sum(0), 1)[:, None]
    seen = vis.sum(0) > 1
    q, _ = project_views(fused, obs["intrinsic"], obs["extrinsic"])
    reproj = np.linalg.norm(q - px, axis=-1)[vis & seen[None]]
    s, r, t = umeyama(fused[seen], c.vertices_gt[seen])
    err = np.linalg.norm(apply_similarity(fused[seen], s, r, t) - c.vertices_gt[seen], axis=1)
    return float(err.mean()), float(np.median(reproj))


def test_none_is_exact_up_to_scale(cap):
    from vggtface.stages.geometry import CONTRACT as GEOMETRY
    from vggtface.stages.uv import CONTRACT as UV

    g = geometry_observation(cap, "none", seed=5)
    GEOMETRY.validate(Result(arrays=g), {"frames": _Frames(cap.views)}, "oracle")
    surf = cap.depth > 0
    scale = float(np.median(g["depth"][surf] / cap.depth[surf]))
    assert np.allclose(g["depth"][surf], cap.depth[surf] * scale, rtol=1e-6)
    assert np.allclose(g["intrinsic"], cap.intrinsic, rtol=1e-7)
    assert np.allclose(g["extrinsic"][:, :, :3], cap.extrinsic[:, :, :3], atol=1e-7)
    assert np.allclose(g["extrinsic"][:, :, 3], cap.extrinsic[:, :, 3] * scale, atol=1e-6 * scale)
    for i in range(cap.views):
        gt = unproject_depth(cap.depth[i], cap.intrinsic[i], cap.extrinsic[i])[surf[i]] * scale
        assert np.abs(g["points"][i][surf[i]] - gt).max() < 2e-6 * scale
    assert np.all(g["depth"] > 0) and np.all(g["depth_conf"] >= 1)
    u = uv_observation(cap, "none", seed=5)
    UV.validate(Result(arrays=u), {"frames": _Frames(cap.views)}, "oracle")
    assert np.array_equal(u["uv"][cap.coverage], cap.uv[cap.coverage])
    assert np.array_equal(u["mask"], cap.coverage.astype(np.float32))


@pytest.mark.parametrize("level", ["none", "typical", "stress"])
def test_world_is_view_zero_and_output_is_seeded(cap, level):
    g = geometry_observation(cap, level, seed=2)
    assert np.allclose(g["extrinsic"][0], np.eye(3, 4), atol=1e-6)
    again = geometry_observation(cap, level, seed=2)
    assert all(np.array_equal(g[k], again[k]) for k in g)
    u, u2 = uv_observation(cap, level, seed=2), uv_observation(cap, level, seed=2)
    assert np.array_equal(u["uv"], u2["uv"]) and np.array_equal(u["mask"], u2["mask"])
    if level != "none":
        other = geometry_observation(cap, level, seed=3)
        assert not np.allclose(other["points"], g["points"])


def test_cameras_agree_with_depth_except_at_stress(cap):
    """The learned lesson: the typical error is a distorted scene seen by cameras that explain it
    (sub-pixel-ish reprojection of fused points), `stress` has large independent pose errors."""
    f = float(cap.intrinsic[0, 0, 0])
    err = {}
    for level in ("none", "low", "typical", "hard", "stress"):
        mean_err, reproj = _fuse(cap, geometry_observation(cap, level, seed=0))
        err[level] = mean_err
        angle = reproj / f  # radians
        if level in ("none", "low", "typical"):
            assert angle < np.deg2rad(0.15), (level, reproj)
        if level == "stress":
            assert angle > np.deg2rad(0.4), reproj
    assert err["none"] < 0.7e-3  # nearest-pixel sampling at 160 px
    assert err["none"] < err["low"] < err["typical"] < err["hard"]
    assert 0.5e-3 < err["typical"] < 3e-3


def test_without_the_scene_warp_only_the_warp_is_gone(cap, monkeypatch):
    """scene_warp=False leaves out the level's stretch and bumps and nothing else: a level made of the warp alone
    is then exact (as `none`, up to scale), and at `hard` the other errors are the same draws (the focals) while
    the fused points come nearer the truth."""
    import vggtface.synth.noise as noise

    warp_only = noise.NoiseLevel(stretch=0.02, bumps=0.0015)
    monkeypatch.setitem(noise.LEVELS, "low", warp_only)
    exact = geometry_observation(cap, "none", seed=4)
    warped = geometry_observation(cap, "low", seed=4)
    plain = geometry_observation(cap, "low", seed=4, scene_warp=False)
    surf = cap.depth > 0
    scale = float(np.median(plain["depth"][surf] / exact["depth"][surf]))
    assert np.allclose(plain["depth"][surf], exact["depth"][surf] * scale, rtol=1e-5)
    assert np.allclose(plain["extrinsic"][:, :, :3], exact["extrinsic"][:, :, :3], atol=1e-6)
    warped_scale = float(np.median(warped["depth"][surf] / exact["depth"][surf]))
    moved = np.abs(warped["depth"][surf] / warped_scale - exact["depth"][surf]).max()
    assert moved > 1e-3 * exact["depth"][surf].mean()
    # the per-pixel depth noise is the same draw with the warp and without it (no focal error here to keep the
    # pose fit, and so the random stream, in step by chance)
    monkeypatch.setitem(noise.LEVELS, "low", noise.NoiseLevel(stretch=0.02, bumps=0.0015, depth_pixel=0.001))
    noisy_warped = geometry_observation(cap, "low", seed=4)
    noisy_plain = geometry_observation(cap, "low", seed=4, scene_warp=False)
    for i in range(cap.views):
        drawn_warped = noisy_warped["depth"][i][surf[i]] / warped["depth"][i][surf[i]]
        drawn_plain = noisy_plain["depth"][i][surf[i]] / plain["depth"][i][surf[i]]
        assert drawn_plain.std() > 5e-4 and np.corrcoef(drawn_warped, drawn_plain)[0, 1] > 0.99
    monkeypatch.undo()

    hard = geometry_observation(cap, "hard", seed=0)
    hard_plain = geometry_observation(cap, "hard", seed=0, scene_warp=False)
    assert np.array_equal(hard["intrinsic"], hard_plain["intrinsic"])
    _, info = geometry_observation(cap, "hard", seed=0, return_info=True, scene_warp=False)
    assert info["stretch"] == 0.0 and info["bumps"] == 0.0 and info["depth_smooth"] == noise.LEVELS["hard"].depth_smooth
    assert _fuse(cap, hard_plain)[0] < 0.9 * _fuse(cap, hard)[0]  # 1.5 against 1.8 mm


def test_flying_pixels_only_above_none(cap):
    def n_flying(obs):
        d = obs["depth"]
        near = np.array([d[i][cap.depth[i] > 0].max() for i in range(cap.views)])[:, None, None]
        far = np.array([d[i][cap.depth[i] == 0].max() for i in range(cap.views)])[:, None, None]
        return int(((d > near * 1.05) & (d < far * 0.95)).sum())

    assert n_flying(geometry_observation(cap, "none")) == 0
    assert n_flying(geometry_observation(cap, "typical")) > 20


def test_uv_errors_grow_near_eyes_and_mouth_and_off_the_face(cap):
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree

    u = uv_observation(cap, "typical", seed=0)
    assert u["uv"].dtype == np.float32 and u["uv"].min() >= 0 and u["uv"].max() <= 1
    assert u["mask"].min() >= 0 and u["mask"].max() <= 1
    soft = (u["mask"] > 0.05) & (u["mask"] < 0.95)
    assert soft.sum() > 0.02 * cap.coverage.sum()
    cov = cap.coverage
    err = np.linalg.norm(u["uv"] - cap.uv, axis=-1)[cov]
    d, _ = cKDTree(cap.hotspots_uv).query(cap.uv[cov])
    near, far = err[d < 0.02].mean(), err[d > 0.12].mean()
    assert near > 1.5 * far and 5e-4 < far < 5e-3
    exact = uv_observation(cap, "none")
    outside = np.stack([distance_transform_edt(~c) > 20 for c in cov])
    assert np.abs(u["uv"] - exact["uv"])[outside].mean() > 0.03  # garbage off the face
    assert u["mask"][outside].max() < 1e-3


def test_unknown_level():
    from vggtface.synth.noise import noise_level

    with pytest.raises(ValueError, match="none, low, typical, hard, stress"):
        noise_level("medium")


def test_the_oracle_geometry_passes_scene_warp_and_records_it(cap, tmp_path):
    """geometry.scene_warp=false reaches the observation; the artifact's attrs hold the magnitudes used."""
    from vggtface.plugins.synthetic.oracle import OracleGeometry
    from vggtface.synth import write_capture

    write_capture(cap, tmp_path / "cap")
    plugin = OracleGeometry()
    kept = plugin.run({}, plugin.Params(capture=str(tmp_path / "cap"), level="hard"))
    left = plugin.run({}, plugin.Params(capture=str(tmp_path / "cap"), level="hard", scene_warp=False))
    assert kept.attrs["noise"]["bumps"] == 0.0015 and left.attrs["noise"]["bumps"] == 0.0
    changed = plugin.changed_params(plugin.Params(level="hard", scene_warp=False))
    assert changed == {"level": "hard", "scene_warp": False}  # the cache key knows it
    direct = geometry_observation(cap, "hard", 0, scene_warp=False)
    assert np.array_equal(left.arrays["depth"], direct["depth"]) and not np.array_equal(
        kept.arrays["depth"], left.arrays["depth"]
    )
