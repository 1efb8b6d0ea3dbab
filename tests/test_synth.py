"""Synthetic captures: face frame, metric scale, person change, phone cameras, rendered maps, I/O."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vggtface.geometry import camera_centers, project_views, umeyama, unproject_depth
from vggtface.synth import load_capture, make_capture, write_capture
from vggtface.synth.face import boundary_loops, face_frame, metric_scale
from vggtface.synth.shapes import half_ellipsoid


@pytest.fixture(scope="module")
def small():
    v, f, uv = half_ellipsoid()
    return v, f, uv, make_capture(v, f, uv, views=6, size=128, uv_size=120, seed=3)


def _flame(shared):
    import trimesh

    root = shared("data", "flame_face")
    mesh = trimesh.load(root / "flame_face_template.ply", process=False)
    uvs = np.load(root / "flame_face_template_uvs.npy")
    regions = {k: np.asarray(x) for k, x in json.loads((root / "flame_face_regions.json").read_text()).items()
               if not k.endswith("_refine")}
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), uvs, regions


def test_face_frame_of_flame_template(shared):
    v, f, uv, regions = _flame(shared)
    # FLAME face region: looks along +x, up is +z; eyes ~0.21 apart in template units
    for given in (regions, None):  # from eye/mouth regions, and from the UV layout alone
        fr = face_frame(v, f, uv, given)
        assert fr.front @ np.array([1.0, 0, 0]) > 0.95
        assert fr.up @ np.array([0, 0, 1.0]) > 0.9
    s = metric_scale(fr)
    assert 0.14 < fr.width * s < 0.16 and s < 0.5  # rescaled to about 15 cm
    loops = boundary_loops(f)
    assert len(loops) == 4  # outer rim, two eyes, mouth


def test_face_frame_flipped_winding_and_metric_template(small):
    v, f, uv, _ = small
    fr = face_frame(v, f[:, ::-1], uv)  # inward winding: the rim still decides the front
    assert np.allclose(fr.front, [0, 0, 1], atol=1e-3) and np.allclose(fr.up, [0, 1, 0], atol=1e-3)
    assert metric_scale(fr) == 1.0  # 12 cm wide: already metric


def test_capture_geometry_conventions(small):
    v, f, uv, c = small
    assert c.views == 6 and c.size == 128 and c.uv_size == 120
    assert np.allclose(c.extrinsic[0], np.eye(3, 4))
    r = c.extrinsic[:, :, :3]
    assert np.allclose(r @ r.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    # cameras 0.5-0.9 m from the face centre, looking at it
    centre = c.vertices_gt.mean(0)
    dist = np.linalg.norm(camera_centers(c.extrinsic) - centre, axis=1)
    assert dist.min() > 0.45 and dist.max() < 0.95
    px, z = project_views(centre[None], c.intrinsic, c.extrinsic)
    assert np.all(np.abs(px - c.size / 2) < 0.12 * c.size) and np.all(z > 0)
    # view 0 is the most frontal one, the sweep spans a wide yaw range
    axis = c.extrinsic[:, 2, :3]  # viewing directions in the world
    angles = np.degrees(np.arccos(np.clip(axis @ axis[0], -1, 1)))
    assert angles.max() > 50
    # person change: a few mm, same topology
    d = np.linalg.norm(c.vertices_gt - c.template_vertices, axis=1)
    assert 0.5e-3 < d.mean() < 6e-3
    s, _, _ = umeyama(c.template_vertices, v)
    assert abs(s - 1.0) < 1e-9  # the template was already metric


def test_depth_uv_and_masks_agree_with_the_mesh(small):
    v, f, uv, c = small
    for i in range(c.views):
        cov = c.depth[i] > 0
        assert np.array_equal(cov, c.tri_id[i] >= 0)
        assert np.all(c.mask[i] <= cov) and c.mask[i].sum() > 0.8 * cov.sum()
        # unprojected depth lies on the triangle the pixel names
        pts = unproject_depth(c.depth[i], c.intrinsic[i], c.extrinsic[i])[cov].astype(np.float64)
        tri = c.vertices_gt[c.faces[c.tri_id[i][cov]]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        assert np.abs(np.einsum("pc,pc->p", pts - tri[:, 0], n)).max() < 2e-6
    # UV at the pixel of a visible vertex is close to that vertex's UV
    k_uv = c.intrinsic_at(c.uv_size)
    px, z = project_views(c.vertices_gt, k_uv, c.extrinsic)
    ix = np.floor(px).astype(int)
    inside = np.all((ix >= 0) & (ix < c.uv_size), axis=-1)
    vv, nn = np.nonzero(inside)
    cov = c.coverage[vv, ix[vv, nn, 1], ix[vv, nn, 0]]
    got = c.uv[vv, ix[vv, nn, 1], ix[vv, nn, 0]][cov]
    err = np.linalg.norm(got - uv[nn[cov]], axis=1)
    assert cov.sum() > 100 and np.median(err) < 0.01
    assert c.images.dtype == np.uint8 and c.images.shape == (6, 128, 128, 3)
    face = c.images[0][c.mask[0]].astype(float).mean(0)
    assert face[0] > face[2] + 20  # skin tone: red above blue on the face


def test_capture_is_seeded(small):
    v, f, uv, c = small
    again = make_capture(v, f, uv, views=6, size=128, uv_size=120, seed=3)
    other = make_capture(v, f, uv, views=6, size=128, uv_size=120, seed=4)
    assert np.array_equal(again.images, c.images) and np.array_equal(again.depth, c.depth)
    assert not np.allclose(other.vertices_gt, c.vertices_gt)


def test_write_and_load_round_trip(small, tmp_path):
    import trimesh

    _, _, _, c = small
    out = write_capture(c, tmp_path / "cap")
    assert sorted(p.name for p in out.glob("view_*.png")) == [f"view_{i:02d}.png" for i in range(6)]
    info = json.loads((out / "capture.json").read_text())
    assert info["units"] == "metres" and info["views"] == 6 and info["size"] == 128 and info["level"] == "typical"
    back = load_capture(out)
    for name in (
        "vertices_gt",
        "faces",
        "uvs",
        "extrinsic",
        "intrinsic",
        "depth",
        "uv",
        "coverage",
        "mask",
        "tri_id",
        "images",
    ):
        assert np.array_equal(getattr(back, name), getattr(c, name)), name
    gt = trimesh.load(out / "ground_truth.ply", process=False)
    assert np.allclose(gt.vertices, c.vertices_gt, atol=1e-6) and np.array_equal(gt.faces, c.faces)


def test_bad_arguments():
    v, f, uv = half_ellipsoid(rows=5, cols=5)
    with pytest.raises(ValueError, match="typical"):
        make_capture(v, f, uv, level="medium")
    with pytest.raises(ValueError, match="uvs"):
        make_capture(v, f, uv[:-1])
    with pytest.raises(FileNotFoundError, match="synthetic.npz"):
        load_capture("/nonexistent/capture")


def test_flame_capture_is_metric_and_upright(shared):
    v, f, uv, regions = _flame(shared)
    c = make_capture(v, f, uv, views=3, size=128, uv_size=128, regions=regions)
    assert 0.3 < c.template_scale < 0.35  # the shared template is about 0.47 units wide
    px, _ = project_views(c.vertices_gt, c.intrinsic[:1], c.extrinsic[:1])
    eyes = np.concatenate([regions["left_eye_indices"], regions["right_eye_indices"]])
    mouth = regions["mouth_indices"]
    assert px[0, eyes, 1].mean() < px[0, mouth, 1].mean() - 10  # eyes above the mouth
    # the subject's left eye appears on the image's right in the frontal view 0
    assert px[0, regions["left_eye_indices"], 0].mean() > px[0, regions["right_eye_indices"], 0].mean()
    ipd = np.linalg.norm(
        c.vertices_gt[regions["left_eye_indices"]].mean(0) - c.vertices_gt[regions["right_eye_indices"]].mean(0)
    )
    assert 0.05 < ipd < 0.09  # metres


def test_uv_layout_gives_up_without_regions(small):
    v, f, uv, c = small
    top, bottom = np.argmin(uv[:, 1]), np.argmax(uv[:, 1])  # v grows downwards
    px, _ = project_views(c.vertices_gt[[top, bottom]], c.intrinsic, c.extrinsic)
    assert np.all(px[:, 0, 1] < px[:, 1, 1])
