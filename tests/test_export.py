"""vggtface inspect --export: PNG views, PLY point clouds and mesh files of a workspace's artifacts."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from tests.test_inspection import BG, HU, N, S, V, H, W, _put, build_workspace
from vggtface import export as ex
from vggtface import inspection as insp
from vggtface.errors import UserError


@pytest.fixture
def ws(tmp_path):
    return build_workspace(tmp_path / "ws")


def test_colormap_anchors_and_dots():
    c = ex.colormap(np.array([0.0, 1.0, 2.0, -1.0, np.nan]))
    assert c[0].tolist() == [0x44, 0x01, 0x54] and c[1].tolist() == [0xFD, 0xE7, 0x25]
    assert c[2].tolist() == c[1].tolist() and c[3].tolist() == c[0].tolist() == c[4].tolist()
    lum = ex.colormap(np.linspace(0, 1, 50)).astype(float) @ [0.3, 0.59, 0.11]
    assert np.all(np.diff(lum) > 0)  # perceptually ordered
    img = np.zeros((6, 8, 3), np.uint8)
    out = ex.draw_dots(img, np.array([[0.5, 0.5], [7.9, 5.1], [np.nan, 1.0]]),
                       np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]]), radius=1.0)
    red = np.all(out == (255, 0, 0), axis=-1)
    assert set(zip(*np.nonzero(red))) == {(0, 0), (0, 1), (1, 0)}  # clipped plus-shaped disk
    green = np.all(out == (0, 255, 0), axis=-1)
    assert set(zip(*np.nonzero(green))) == {(5, 7), (4, 7), (5, 6)}
    assert not np.any(np.all(out == (0, 0, 255), axis=-1)) and img.sum() == 0


def _png(path):
    return np.asarray(Image.open(path).convert("RGB"))


def test_export_pngs(ws, tmp_path):
    w, d = ws
    out = tmp_path / "out"
    paths = ex.export(w, out)
    assert all(p.exists() for p in paths) and len(set(paths)) == len(paths)
    rel = {p.relative_to(out).as_posix() for p in paths}
    for i in range(V):
        for name in (f"frames/view_{i:02d}.png", f"geometry/depth_{i:02d}.png", f"geometry/depth_conf_{i:02d}.png",
                     f"uv/uv_{i:02d}.png", f"uv/mask_{i:02d}.png", f"tracks/overlay_{i:02d}.png",
                     f"geometry/points_{i:02d}.ply"):
            assert name in rel
    assert not any(r.startswith("mesh/") for r in rel)  # not run -> skipped

    assert np.array_equal(_png(out / "frames/view_01.png"), d["images"][1])
    sheet = Image.open(out / "frames/sheet.png")
    assert sheet.size == (2 * S + 2, 2 * S + 2)  # 3 views on a 2x2 grid, 2 px gaps

    depth = _png(out / "geometry/depth_00.png")
    assert depth.shape == (H, W, 3)
    assert depth[0, 0].tolist() == [0, 0, 0]  # zero depth -> black
    assert depth[0, 2].tolist() == [0x44, 0x01, 0x54]  # below the 1st percentile -> darkest
    assert depth[-1, -1].tolist() == [0xFD, 0xE7, 0x25]  # farthest -> yellow
    assert depth[H // 2, W // 2].tolist() not in ([0, 0, 0], [0x44, 0x01, 0x54], [0xFD, 0xE7, 0x25])

    uvp = _png(out / "uv/uv_02.png")
    assert uvp.shape == (HU, HU, 3)
    assert uvp[5, 6].tolist() == [255, 0, 0]  # u=1, v=0, in mask
    assert uvp[7, 8].tolist() == [64, 64, 0]  # u=v=1 outside the mask: dimmed
    assert uvp[0, 0].tolist() == [0, 0, 0]
    maskp = _png(out / "uv/mask_00.png")
    assert (
        maskp[7, 8].tolist() == [0, 0, 0]
        and maskp[9, 9].tolist() == [128, 128, 128]
        and maskp[0, 0].tolist() == [255] * 3
    )

    assert not any(r.startswith("uv/occluder") for r in rel)  # this uv artifact has no occluder masks

    ov = _png(out / "tracks/overlay_00.png")
    assert ov.shape == (H, W, 3)  # backbone resolution, not the crop size
    assert ov[20, 10].tolist() == [255, 0, 0] and ov[21, 11].tolist() == [255, 0, 0]  # vertex 0: uv (1,0)
    assert ov[3, 35].tolist() == list(BG)  # invisible track not drawn
    assert ov[0, 0].tolist() == list(BG)  # frame resized underneath
    stacked = ex.uv_colors(d["uvs"][2:6]).tolist()
    assert ov[30, 30].tolist() in stacked  # visible vertices 2..5 overlap at (30.5, 30.5)
    assert _png(out / "tracks/overlay_01.png")[30, 30].tolist() == list(BG)  # not visible in view 1


def test_export_plys(ws, tmp_path):
    import trimesh

    w, d = ws
    out = tmp_path / "out"
    ex.export(w, out, stages=["geometry", "tracks", "fusion", "solve", "template"], conf_quantile=0.0)
    assert not (out / "frames").exists()
    g0 = trimesh.load(out / "geometry/points_00.ply")
    assert len(g0.vertices) == H * W - 1  # all valid pixels
    np.testing.assert_allclose(g0.vertices[0], d["points"][0, 0, 1], rtol=1e-6)
    assert np.all(g0.colors[:, :3] == BG)  # coloured by the (resized) frame image
    assert len(trimesh.load(out / "geometry/points_01.ply").vertices) == H * W
    cams = trimesh.load(out / "geometry/cameras.ply")
    np.testing.assert_allclose(cams.vertices[:, 2], -(np.arange(V) + 1.0))

    tr = trimesh.load(out / "tracks/points.ply")
    assert len(tr.vertices) == int(d["visible"].sum())
    fu = trimesh.load(out / "fusion/points.ply")
    np.testing.assert_allclose(fu.vertices, d["verts"], rtol=1e-6)
    assert fu.colors[0, :3].tolist() == [255, 0, 0] and fu.colors[-1, :3].tolist() == [128, 128, 128]
    so = trimesh.load(out / "solve/points.ply")
    np.testing.assert_allclose(so.vertices, d["verts"] + 1, rtol=1e-6)
    assert so.colors[1, :3].tolist() == [128, 128, 128]  # vertex 1 has no inlier track
    tm = trimesh.load(out / "template/template.ply", process=False)
    assert len(tm.vertices) == N and len(tm.faces) == len(d["faces"])
    np.testing.assert_array_equal(tm.faces, d["faces"])

    ex.export(w, out / "q", stages=["geometry"], conf_quantile=0.5)
    n_half = len(trimesh.load(out / "q/geometry/points_01.ply").vertices)
    assert n_half == H * W // 2  # conf values 1..1600 distinct: top half kept


def test_export_mesh_files_and_errors(ws, tmp_path):
    w, d = ws
    _put(
        w,
        "mesh",
        "me0",
        {"vertices": d["verts"], "faces": d["faces"], "uvs": d["uvs"], "kept": np.arange(N, dtype=np.int32)},
        files={"mesh.ply": b"ply-bytes", "cameras/cameras.txt": b"# cams"},
        inputs={"solve": "s0", "template": "t0"},
    )
    paths = ex.export(w, tmp_path / "o", stages=["mesh"])
    assert sorted(p.relative_to(tmp_path / "o").as_posix() for p in paths) == [
        "mesh/files/cameras/cameras.txt",
        "mesh/files/mesh.ply",
    ]
    assert (tmp_path / "o/mesh/files/mesh.ply").read_bytes() == b"ply-bytes"
    assert "mesh.ply  (9 B)" in insp.summarize(w, "mesh")
    with pytest.raises(UserError, match="Unknown stage 'depth'"):
        ex.export(w, tmp_path / "x", stages=["depth"])
    with pytest.raises(UserError, match="conf_quantile"):
        ex.export(w, tmp_path / "x", conf_quantile=1.0)


def test_export_writes_the_occluder_masks_where_the_uv_stage_made_them(tmp_path):
    from tests.test_inspection import _put

    w, d = build_workspace(tmp_path / "ws")
    occluder = np.zeros_like(d["mask"])
    occluder[:, :4] = 1.0  # hair over the top rows
    _put(w, "uv", "u1", {"uv": d["uv"], "mask": d["mask"], "occluder": occluder}, inputs={"frames": "f0"})
    out = tmp_path / "out"
    rel = {p.relative_to(out).as_posix() for p in ex.export(w, out, stages=["uv"])}
    assert {f"uv/occluder_{i:02d}.png" for i in range(V)} <= rel
    occ = _png(out / "uv/occluder_01.png")
    assert occ[0, 0].tolist() == [255] * 3 and occ[-1, -1].tolist() == [0, 0, 0]
    from vggtface.report import stage_summary

    assert stage_summary("uv", w.current("uv")) == f"{V} UV maps at {HU} x {HU}, with occluder masks"
    _put(w, "uv", "u0", {"uv": d["uv"], "mask": d["mask"]}, inputs={"frames": "f0"})
    assert stage_summary("uv", w.current("uv")) == f"{V} UV maps at {HU} x {HU}"
