"""Imports: geometry=npz, uv=folder and frames=folder (the official VGGTFace preprocessed layout);
an npz that is physically invalid refused at import through the CLI, non-finite pixels masked."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from tests.cli_support import TOYS, clean, kept, toy_workspace
from tests.doubles.artifact_double import ArtifactDouble
from vggtface.artifacts import Workspace
from vggtface.cli import main
from vggtface.errors import UserError
from vggtface.plugin import Result
from vggtface.plugins.frames.auto import AutoFrames
from vggtface.plugins.frames.folder import FolderFrames
from vggtface.plugins.imports.npz_geometry import NpzGeometry
from vggtface.plugins.imports.uv_folder import FolderUV
from vggtface.stages.frames import CONTRACT as FRAMES
from vggtface.stages.geometry import CONTRACT as GEOMETRY
from vggtface.stages.uv import CONTRACT as UV


def _rot(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _geometry(v: int = 2, h: int = 4, w: int = 5):
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 2, (v, h, w)).astype(np.float32)
    k = np.tile(np.array([[10.0, 0, (w - 1) / 2], [0, 11.0, (h - 1) / 2], [0, 0, 1]], np.float32), (v, 1, 1))
    ext = np.stack([np.hstack([_rot(0.3 * i), [[0.1 * i], [0.0], [0.2]]]) for i in range(v)]).astype(np.float32)
    return depth, k, ext


def _frames(v: int) -> ArtifactDouble:
    return ArtifactDouble({"images": np.zeros((v, 8, 8, 3), np.uint8)})


def test_npz_geometry_integer_centres_unprojected(tmp_path):
    depth, k, ext = _geometry()
    np.savez(tmp_path / "g.npz", depth=depth[..., None], intrinsic=k, extrinsic=ext)
    p = NpzGeometry()
    params = p.Params(path=str(tmp_path / "g.npz"))
    res = p.run({"frames": _frames(2)}, params)
    GEOMETRY.validate(res, {"frames": _frames(2)}, "npz")
    np.testing.assert_allclose(res.arrays["intrinsic"][:, :2, 2], [[2.5, 2.0], [2.5, 2.0]])
    np.testing.assert_array_equal(res.arrays["depth_conf"], np.ones_like(depth))
    # expected: pixel (col, row) of VGGT's integer-centre convention, unprojected by hand
    v, row, col = 1, 3, 2
    ray = np.linalg.inv(k[v].astype(np.float64)) @ np.array([col, row, 1.0])
    world = ext[v, :, :3].T.astype(np.float64) @ (depth[v, row, col] * ray - ext[v, :, 3])
    np.testing.assert_allclose(res.arrays["points"][v, row, col], world, atol=1e-5)
    assert res.attrs["points_from"] == "depth (unprojected)" and res.attrs["pixel_centers"] == "integer"
    assert p.resources(params)["npz"].startswith("sha256:")


def test_npz_geometry_half_centres_points_and_4x4(tmp_path):
    depth, k, ext = _geometry()
    ext44 = np.concatenate([ext, np.tile([[[0, 0, 0, 1]]], (2, 1, 1)).astype(np.float32)], axis=1)
    pts = np.random.default_rng(1).random((2, 4, 5, 3)).astype(np.float32)
    conf = np.full((2, 4, 5), 3.0, np.float32)
    np.savez(tmp_path / "g.npz", depth=depth, intrinsic=k, extrinsic=ext44, points=pts, depth_conf=conf)
    res = NpzGeometry().run(
        {"frames": _frames(2)}, NpzGeometry.Params(path=str(tmp_path / "g.npz"), pixel_centers="half")
    )
    np.testing.assert_array_equal(res.arrays["intrinsic"], k)
    np.testing.assert_array_equal(res.arrays["extrinsic"], ext)
    np.testing.assert_array_equal(res.arrays["points"], pts)
    np.testing.assert_array_equal(res.arrays["depth_conf"], conf)


def test_npz_geometry_reads_vggt_demo_predictions(tmp_path):
    """The VGGT demo's saved predictions: batch axis of 1, depth [..,1], world_points_from_depth."""
    depth, k, ext = _geometry()
    pts = np.random.default_rng(2).random((2, 4, 5, 3)).astype(np.float32)
    np.savez(
        tmp_path / "p.npz",
        depth=depth[None, ..., None],
        depth_conf=depth[None] * 2,
        extrinsic=ext[None],
        intrinsic=k[None],
        world_points_from_depth=pts[None],
        world_points=pts[None] + 9,
        images=np.zeros((1, 2, 3, 4, 5)),
    )
    res = NpzGeometry().run({"frames": _frames(2)}, NpzGeometry.Params(path=str(tmp_path / "p.npz")))
    np.testing.assert_array_equal(res.arrays["points"], pts)
    np.testing.assert_array_equal(res.arrays["depth"], depth)
    np.testing.assert_array_equal(res.arrays["depth_conf"], depth * 2)
    assert res.attrs["points_from"] == "world_points_from_depth"


def test_npz_geometry_validation_names_array_and_shape(tmp_path):
    depth, k, ext = _geometry()
    p = NpzGeometry()
    np.savez(tmp_path / "a.npz", depth=depth, intrinsic=k)
    with pytest.raises(UserError, match="no array 'extrinsic'"):
        p.run({}, p.Params(path=str(tmp_path / "a.npz")))
    np.savez(tmp_path / "b.npz", depth=depth, intrinsic=k[:, :2], extrinsic=ext)
    with pytest.raises(UserError, match=r"'intrinsic' has shape \[2, 2, 3\], expected \[V,3,3\] = \[2,3,3\]"):
        p.run({}, p.Params(path=str(tmp_path / "b.npz")))
    np.savez(tmp_path / "c.npz", depth=depth, intrinsic=k, extrinsic=ext)
    with pytest.raises(UserError, match=r"'depth' has shape \[2, 4, 5\], expected \[V,h,w\] = \[3,\?,\?\]"):
        p.run({"frames": _frames(3)}, p.Params(path=str(tmp_path / "c.npz")))
    np.savez(tmp_path / "d.npz", depth=depth, intrinsic=k, extrinsic=ext, points=np.zeros((2, 4, 4, 3)))
    with pytest.raises(UserError, match=r"'points' has shape \[2, 4, 4, 3\], expected \[V,h,w,3\] = \[2,4,5,3\]"):
        p.run({}, p.Params(path=str(tmp_path / "d.npz")))
    bad = ext.copy()
    bad[0, 0, 0] = np.nan
    np.savez(tmp_path / "e.npz", depth=depth, intrinsic=k, extrinsic=bad)
    with pytest.raises(
        UserError, match="'extrinsic' holds non-finite"
    ):  # (non-finite depth pixels are masked: test_npz_non_finite_pixels_are_masked_and_counted)
        p.run({}, p.Params(path=str(tmp_path / "e.npz")))
    with pytest.raises(UserError, match="does not exist"):
        p.run({}, p.Params(path=str(tmp_path / "none.npz")))
    assert "geometry.path" in p.availability(p.Params())


def test_npz_geometry_refuses_object_arrays_and_cameras_without_a_baseline(tmp_path):
    depth, k, ext = _geometry(v=3)
    p = NpzGeometry()
    ragged = np.empty(3, dtype=object)
    ragged[:] = [e for e in ext]
    np.savez(tmp_path / "o.npz", depth=depth, intrinsic=k, extrinsic=ragged)
    with pytest.raises(UserError, match=r"o.npz holds object arrays"):
        p.run({}, p.Params(path=str(tmp_path / "o.npz")))
    np.savez(tmp_path / "same.npz", depth=depth, intrinsic=k, extrinsic=np.repeat(ext[:1], 3, axis=0))
    with pytest.raises(UserError, match="all 3 cameras are identical .* no view has a baseline"):
        p.run({}, p.Params(path=str(tmp_path / "same.npz")))
    turned = np.stack([np.hstack([_rot(0.2 * i), _rot(0.2 * i) @ np.array([[0.0], [0.0], [0.5]])]) for i in range(3)])
    # C = -R^T t is one point for every view: turned about one centre
    np.savez(tmp_path / "turned.npz", depth=depth, intrinsic=k, extrinsic=turned.astype(np.float32))
    with pytest.raises(UserError, match=r"camera centres coincide \(rotation only\)"):
        p.run({}, p.Params(path=str(tmp_path / "turned.npz")))
    np.savez(tmp_path / "ok.npz", depth=depth, intrinsic=k, extrinsic=ext)
    assert p.run({}, p.Params(path=str(tmp_path / "ok.npz"))).arrays["extrinsic"].shape == (3, 3, 4)


def _layout(root, names=("b", "a", "c"), s=32, su=16):
    rng = np.random.default_rng(0)
    for d in ("mv_image", "uv", "mask"):
        (root / d).mkdir(parents=True)
    imgs, uvs, masks = {}, {}, {}
    for n in names:
        imgs[n] = rng.integers(0, 256, (s, s, 3), dtype=np.uint8)
        Image.fromarray(imgs[n]).save(root / "mv_image" / f"{n}.png")
        uvs[n] = rng.random((su, su, 2)).astype(np.float32)
        np.save(root / "uv" / f"{n}_uv.npy", uvs[n])
        masks[n] = np.full((s, s), 0.4, np.float32)
        masks[n][: s // 2] = 0.8
        np.save(root / "mask" / f"{n}.npy", masks[n])
    return imgs, uvs, masks


def test_frames_folder_reads_layout_images(tmp_path):
    imgs, _, _ = _layout(tmp_path / "pre")
    p = FolderFrames()
    res = p.run({}, p.Params(input=str(tmp_path / "pre")))
    FRAMES.validate(res, {}, "folder")
    np.testing.assert_array_equal(res.arrays["images"], np.stack([imgs[n] for n in "abc"]))
    np.testing.assert_array_equal(res.arrays["crop"], np.tile([[0, 0, 32, 1]], (3, 1)).astype(np.float32))
    auto = AutoFrames()
    res2 = auto.run({}, auto.Params(input=str(tmp_path / "pre")))
    assert res2.attrs["input_kind"] == "folder" and res2.attrs["sources"] == res.attrs["sources"]
    assert auto.resources(auto.Params(input=str(tmp_path / "pre"))) == p.resources(
        p.Params(input=str(tmp_path / "pre"))
    )
    Image.fromarray(np.zeros((32, 30, 3), np.uint8)).save(tmp_path / "pre" / "mv_image" / "d.png")
    with pytest.raises(UserError, match=r"d\.png is 30x32"):
        p.run({}, p.Params(input=str(tmp_path / "pre")))
    with pytest.raises(UserError, match="no mv_image"):
        p.run({}, p.Params(input=str(tmp_path)))


def test_uv_folder_matches_views_by_stem(tmp_path):
    _, uvs, masks = _layout(tmp_path / "pre")
    frames_res = FolderFrames().run({}, FolderFrames.Params(input=str(tmp_path / "pre")))
    frames = ArtifactDouble(frames_res.arrays, frames_res.attrs)
    p = FolderUV()
    res = p.run({"frames": frames}, p.Params())  # path from the frames' input
    UV.validate(res, {"frames": frames}, "folder")
    np.testing.assert_array_equal(res.arrays["uv"], np.stack([uvs[n] for n in "abc"]))
    assert res.arrays["mask"].shape == (3, 16, 16)
    # mask / max (as the official loader), then resized to the UV grid: rows 0-7 -> 1.0, rows 8-15 -> 0.5
    np.testing.assert_allclose(res.arrays["mask"][:, :7], 1.0, atol=1e-6)
    np.testing.assert_allclose(res.arrays["mask"][:, 9:], 0.5, atol=1e-6)
    # frames in another order: matched by stem, not position
    frames2 = ArtifactDouble({"images": np.zeros((2, 8, 8, 3), np.uint8)}, {"sources": ["/x/c.jpg", "/x/a.jpg"]})
    res = p.run({"frames": frames2}, p.Params(path=str(tmp_path / "pre"), mask="none"))
    np.testing.assert_array_equal(res.arrays["uv"], np.stack([uvs["c"], uvs["a"]]))
    np.testing.assert_array_equal(res.arrays["mask"], 1.0)
    assert p.resources(p.Params(path=str(tmp_path / "pre")))["uv_files"].startswith("sha256:")
    # without uv.path the UV files are read through the frames' input: they are part of its identity
    before = FolderFrames().resources(FolderFrames.Params(input=str(tmp_path / "pre")))
    np.save(tmp_path / "pre" / "uv" / "a_uv.npy", np.zeros((16, 16, 2), np.float32))
    after = FolderFrames().resources(FolderFrames.Params(input=str(tmp_path / "pre")))
    assert before["input"] == after["input"] and before["uv"] != after["uv"]
    assert "occluder" not in res.arrays and "occluder" not in after  # the official layout has none


def test_uv_folder_reads_an_occluder_folder_where_the_layout_has_one(tmp_path):
    _layout(tmp_path / "pre")
    (tmp_path / "pre" / "occluder").mkdir()
    for n, value in zip("abc", (0.0, 0.5, 1.0)):
        np.save(tmp_path / "pre" / "occluder" / f"{n}.npy", np.full((32, 32), value, np.float32))
    frames_res = FolderFrames().run({}, FolderFrames.Params(input=str(tmp_path / "pre")))
    frames = ArtifactDouble(frames_res.arrays, frames_res.attrs)
    p = FolderUV()
    res = p.run({"frames": frames}, p.Params())
    UV.validate(res, {"frames": frames}, "folder")
    occluder = res.arrays["occluder"]
    assert occluder.shape == (3, 16, 16) and occluder.dtype == np.float32
    np.testing.assert_allclose(occluder[:, 0, 0], [0.0, 0.5, 1.0])  # not divided by its maximum, unlike the mask
    # the occluder files enter the fingerprint, through uv.path or through the frames' input
    with_path = p.resources(p.Params(path=str(tmp_path / "pre")))
    before = FolderFrames().resources(FolderFrames.Params(input=str(tmp_path / "pre")))
    np.save(tmp_path / "pre" / "occluder" / "a.npy", np.full((32, 32), 0.25, np.float32))
    assert p.resources(p.Params(path=str(tmp_path / "pre")))["occluder_files"] != with_path["occluder_files"]
    assert FolderFrames().resources(FolderFrames.Params(input=str(tmp_path / "pre")))["occluder"] != before["occluder"]
    # uv.occluder_path takes the place of the layout's occluder/
    other = tmp_path / "hair"
    other.mkdir()
    for n in "abc":
        np.save(other / f"{n}.npy", np.full((32, 32), 0.125, np.float32))
    res2 = p.run({"frames": frames}, p.Params(occluder_path=str(other)))
    np.testing.assert_allclose(res2.arrays["occluder"], 0.125)
    assert p.resources(p.Params(path=str(tmp_path / "pre"), occluder_path=str(other)))["occluder_files"] != (
        p.resources(p.Params(path=str(tmp_path / "pre")))["occluder_files"]
    )
    assert "does not exist" in p.availability(p.Params(occluder_path=str(tmp_path / "nowhere")))
    # an occluder outside [0, 1] breaks the uv stage's contract
    bad = Result(arrays={**res.arrays, "occluder": res.arrays["occluder"] + 2.0})
    with pytest.raises(UserError, match="'occluder' must lie in"):
        UV.validate(bad, {"frames": frames}, "folder")


def test_uv_folder_validation(tmp_path):
    _layout(tmp_path / "pre")
    np.save(tmp_path / "pre" / "uv" / "a_uv.npy", np.zeros((16, 16, 3), np.float32))
    frames = ArtifactDouble({"images": np.zeros((3, 8, 8, 3), np.uint8)}, {"sources": ["a.png", "b.png", "c.png"]})
    p = FolderUV()
    with pytest.raises(UserError, match=r"a_uv\.npy has shape \[16, 16, 3\], expected \[H,W,2\]"):
        p.run({"frames": frames}, p.Params(path=str(tmp_path / "pre")))
    with pytest.raises(UserError, match="no uv/ subfolder"):
        p.run({"frames": frames}, p.Params(path=str(tmp_path)))
    assert "no uv/ subfolder" in p.availability(p.Params(path=str(tmp_path)))
    face = ArtifactDouble(
        {"images": np.zeros((3, 8, 8, 3), np.uint8)}, {"sources": ["a", "b", "c"], "crop_mode": "face"}
    )
    with pytest.raises(UserError, match="frames.crop=center"):
        p.run({"frames": face}, p.Params(path=str(tmp_path / "pre"), mask="none"))
    frames4 = ArtifactDouble({"images": np.zeros((4, 8, 8, 3), np.uint8)}, {"sources": ["a", "b", "c", "d"]})
    with pytest.raises(UserError, match=r"holds 3 file\(s\)"):
        p.run({"frames": frames4}, p.Params(path=str(tmp_path / "pre")))


@pytest.fixture
def done(capsys, tmp_path):
    """A workspace with template, frames and geometry complete (toy plugins); returns its path."""
    return toy_workspace(capsys, tmp_path)


def _npz(path, v=2, h=4, w=5, **change):
    k = np.tile(np.array([[10.0, 0, 2], [0, 10.0, 1.5], [0, 0, 1]], np.float32), (v, 1, 1))
    ext = np.tile(np.eye(3, 4, dtype=np.float32), (v, 1, 1))
    ext[:, 2, 3] = 0.5
    ext[:, 0, 3] = 0.1 * np.arange(v)  # the views stand apart (a baseline)
    arrays = {"depth": np.full((v, h, w), 2.0, np.float32), "extrinsic": ext, "intrinsic": k}
    for name, fn in change.items():
        arrays[name] = fn(arrays[name].copy())
    np.savez(path, **arrays)
    return ["--set", "geometry=npz", "--set", f"geometry.path={path}"]


def _set(idx, value):
    def fn(a):
        a[idx] = value
        return a

    return fn


@pytest.mark.parametrize(
    "change, match",
    [
        ({"depth": _set((1, 2, 3), -1.0)}, "holds 1 negative values (first in view 1)"),
        ({"extrinsic": lambda a: a * 0}, "extrinsic of view 0 is no rotation"),
        ({"intrinsic": _set((0, 0, 0), 0.0)}, "intrinsic of view 0 has focal lengths"),
        ({"depth": _set((1,), np.nan)}, "view 1 has no finite depth"),
    ],
)
def test_npz_physically_invalid_is_rejected_at_import(capsys, done, tmp_path, change, match):
    before = (done / "config.json").read_text()
    sets = _npz(tmp_path / "g.npz", **change)
    clean(capsys, ["run", str(done.parent), "-w", str(done), *TOYS, *sets], match)
    assert kept(done) and (done / "config.json").read_text() == before


def test_npz_non_finite_pixels_are_masked_and_counted(capsys, done, tmp_path):
    sets = _npz(tmp_path / "g.npz", depth=_set((0, 1, slice(0, 3)), np.inf))
    capsys.readouterr()
    assert main(["run", str(done.parent), "-w", str(done), *TOYS, *sets]) == 0
    err = capsys.readouterr().err
    assert "3 non-finite pixels of 40" in err and "masked" in err, err
    geo = Workspace(done).current("geometry")
    assert np.all(geo["depth"][0, 1, :3] == 0) and np.all(geo["depth_conf"][0, 1, :3] == 0)
    assert np.isfinite(geo["points"]).all() and np.all(geo["depth"][1] == 2.0)
