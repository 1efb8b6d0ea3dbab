"""mesh=template: region removal, PLY/OBJ with UVs (read back by trimesh), COLMAP model (read
back by pycolmap)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from vggtface.geometry import look_at
from vggtface.errors import UserError
from vggtface.plugins.mesh.colmap_export import camera_params, colmap_text_model
from vggtface.plugins.mesh.template_mesh import TemplateMesh, TemplateMeshParams, remove_vertices
from vggtface.plugins.template.procedural import ProceduralParams, ProceduralTemplate
from vggtface.stages.mesh import CONTRACT


class FakeArtifact:
    """Dict-backed stand-in for vggtface.artifacts.Artifact."""

    def __init__(self, arrays: dict[str, np.ndarray], attrs: dict | None = None):
        self._a, self.attrs = arrays, attrs or {}

    def __getitem__(self, name):
        return self._a[name]

    def __contains__(self, name):
        return name in self._a

    def shape(self, name):
        return self._a[name].shape

    def names(self):
        return sorted(self._a)


def _scene(n_views: int = 4, seed: int = 0, image_size=(518, 518)):
    t = ProceduralTemplate().run({}, ProceduralParams(subdivision=0))
    v = t.arrays["vertices"]
    centre = v.mean(axis=0)
    ext, ks = [], []
    for i, yaw in enumerate(np.linspace(-0.8, 0.8, n_views)):
        c = centre + 0.6 * np.array([np.sin(yaw), 0.1 * i, np.cos(yaw)])
        ext.append(look_at(c, centre, up=np.array([0.0, 1.0, 0.0])))
        f = 600.0 + 10 * i
        ks.append([[f, 0, image_size[0] / 2], [0, f, image_size[1] / 2], [0, 0, 1]])
    rng = np.random.default_rng(seed)
    inliers = rng.random((n_views, len(v))) < 0.7
    solve = FakeArtifact(
        {
            "points": v.astype(np.float32),
            "extrinsic": np.asarray(ext, np.float32),
            "intrinsic": np.asarray(ks, np.float32),
            "inliers": inliers,
        },
        {"image_size": list(image_size)},
    )
    return solve, FakeArtifact(t.arrays), t


def test_remove_vertices_reindexes_faces():
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4]])
    kept, f = remove_vertices(faces, 5, np.array([4]))
    np.testing.assert_array_equal(kept, [0, 1, 2, 3])
    np.testing.assert_array_equal(f, [[0, 1, 2], [1, 3, 2]])
    kept, f = remove_vertices(faces, 5, np.array([1]))
    np.testing.assert_array_equal(kept, [0, 2, 3, 4])
    np.testing.assert_array_equal(f, [[1, 2, 3]])  # (2,3,4) in the new numbering


def test_mesh_removes_mouth_interior_and_writes_readable_files(tmp_path):
    import trimesh

    solve, template, t = _scene()
    res = TemplateMesh().run({"solve": solve, "template": template}, TemplateMeshParams(frame="camera"))
    CONTRACT.validate(res, {}, "template")
    mouth = t.arrays["regions/mouth_interior"]
    n = len(t.arrays["vertices"])
    v, f, uv, kept = (res.arrays[k] for k in ("vertices", "faces", "uvs", "kept"))
    assert len(kept) == n - len(mouth) and not np.any(np.isin(kept, mouth))
    touching = np.any(np.isin(t.arrays["faces"], mouth), axis=1)
    assert len(f) == int((~touching).sum())
    np.testing.assert_array_equal(kept[f], t.arrays["faces"][~touching])  # same triangles
    np.testing.assert_array_equal(v, solve["points"][kept])
    np.testing.assert_array_equal(uv, t.arrays["uvs"][kept])

    ply = trimesh.load(io.BytesIO(res.files["mesh.ply"]), file_type="ply", process=False)
    assert ply.vertices.shape == v.shape and ply.faces.shape == f.shape
    np.testing.assert_allclose(ply.vertices, v, atol=1e-7)
    np.testing.assert_array_equal(ply.faces, f)
    np.testing.assert_allclose(ply.visual.uv, uv, atol=1e-7)

    (tmp_path / "mesh.obj").write_bytes(res.files["mesh.obj"])
    (tmp_path / "mesh.mtl").write_bytes(res.files["mesh.mtl"])
    obj = trimesh.load(tmp_path / "mesh.obj", process=False, maintain_order=True)
    assert obj.vertices.shape == v.shape and obj.faces.shape == f.shape
    np.testing.assert_allclose(obj.vertices, v, atol=1e-6)
    np.testing.assert_array_equal(obj.faces, f)
    np.testing.assert_allclose(obj.visual.uv, uv, atol=1e-6)


def test_colmap_model_reads_back_with_same_cameras(tmp_path):
    import pycolmap

    solve, template, _ = _scene(image_size=(500, 400))
    res = TemplateMesh().run({"solve": solve, "template": template}, TemplateMeshParams(frame="camera"))
    d = tmp_path / "cameras"
    d.mkdir()
    for name, data in res.files.items():
        if name.startswith("cameras/"):
            (tmp_path / name).write_bytes(data)
    assert {"cameras.txt", "images.txt", "points3D.txt"} <= {p.name for p in d.iterdir()}
    rec = pycolmap.Reconstruction(str(d))
    ext, ks = solve["extrinsic"].astype(np.float64), solve["intrinsic"].astype(np.float64)
    assert rec.num_images() == len(ext) and rec.num_cameras() == len(ext)
    for i in range(len(ext)):
        img = rec.images[i + 1]
        cam = rec.cameras[img.camera_id]
        np.testing.assert_allclose(img.cam_from_world().matrix(), ext[i], atol=1e-6)
        assert cam.model_name == "SIMPLE_PINHOLE" and (cam.width, cam.height) == (500, 400)
        np.testing.assert_allclose(cam.params, [ks[i, 0, 0], 250.0, 200.0], atol=1e-4)
    kept = res.arrays["kept"]
    assert rec.num_points3D() == len(kept)
    obs = solve["inliers"][:, kept]
    assert rec.compute_num_observations() == int(obs.sum())
    assert rec.compute_mean_reprojection_error() < 1e-3  # 2D points are the projections


def test_image_size_falls_back_to_principal_point_and_pinhole():
    solve, template, _ = _scene(n_views=2, image_size=(300, 200))
    solve.attrs = {}
    res = TemplateMesh().run({"solve": solve, "template": template}, TemplateMeshParams(colmap_points=False))
    assert res.attrs["image_size"] == [300, 200]
    assert b"SIMPLE_PINHOLE 300 200" in res.files["cameras/cameras.txt"]
    k = np.array([[500.0, 0, 100], [0, 510.0, 80], [0, 0, 1]])
    assert camera_params(k) == ("PINHOLE", [500.0, 510.0, 100.0, 80.0])
    files = colmap_text_model(np.eye(4)[None, :3], k[None], (200, 160))
    assert b"PINHOLE 200 160 500 510 100 80" in files["cameras.txt"]


def test_unknown_region_and_point_count_mismatch_are_user_errors():
    solve, template, _ = _scene(n_views=2)
    with pytest.raises(UserError, match=r"no region 'lips' \(mesh.remove_regions\); it has: .*mouth_interior"):
        TemplateMesh().run({"solve": solve, "template": template}, TemplateMeshParams(remove_regions=["lips"]))
    res = TemplateMesh().run(
        {"solve": solve, "template": template}, TemplateMeshParams(remove_regions=[], colmap=False)
    )
    assert len(res.arrays["kept"]) == len(solve["points"]) and "cameras/cameras.txt" not in res.files
    short = FakeArtifact({**{k: solve[k] for k in solve.names()}, "points": solve["points"][:-1]})
    with pytest.raises(UserError, match="re-run"):
        TemplateMesh().run({"solve": short, "template": template}, TemplateMeshParams())


def test_frame_template_is_the_template_metres_with_the_cameras_moved_along(tmp_path):
    import pycolmap
    from scipy.spatial.transform import Rotation

    from vggtface.geometry import apply_similarity

    solve, template, t = _scene(image_size=(500, 400))
    rot = Rotation.from_euler("xyz", [0.3, -0.5, 0.2]).as_matrix()
    s, tr = 7.5, np.array([0.4, -1.0, 2.0])  # the solve in another frame at the backbone's scale: x_solve = s R x + t
    pts = apply_similarity(solve["points"].astype(np.float64), s, rot, tr)
    ext = solve["extrinsic"].astype(np.float64)
    r_new = ext[:, :, :3] @ rot.T
    ext_solve = np.concatenate([r_new, (s * ext[:, :, 3] - r_new @ tr)[..., None]], axis=2)
    moved = type(solve)(
        {
            **{k: solve[k] for k in solve.names()},
            "points": pts.astype(np.float32),
            "extrinsic": ext_solve.astype(np.float32),
        },
        solve.attrs,
    )
    res = TemplateMesh().run({"solve": moved, "template": template}, TemplateMeshParams())
    assert res.attrs["frame"] == "template" and abs(res.attrs["similarity"]["scale"] - 1 / s) < 1e-5
    kept = res.arrays["kept"]
    np.testing.assert_allclose(
        res.arrays["vertices"], t.arrays["vertices"][kept], atol=2e-5
    )  # back in the template's metres
    np.testing.assert_allclose(res.arrays["extrinsic"], ext, atol=2e-5)  # and the cameras with it
    camera = TemplateMesh().run({"solve": moved, "template": template}, TemplateMeshParams(frame="camera"))
    np.testing.assert_allclose(camera.arrays["vertices"], pts[kept], atol=1e-5)
    d = tmp_path / "cameras"
    d.mkdir()
    for name, data in res.files.items():
        if name.startswith("cameras/"):
            (tmp_path / name).write_bytes(data)
    rec = pycolmap.Reconstruction(str(d))
    assert rec.compute_mean_reprojection_error() < 1e-3  # points and cameras in the same frame
    np.testing.assert_allclose(rec.images[1].cam_from_world().matrix(), ext[0], atol=2e-5)


def test_colmap_model_writes_the_frames_it_names_at_the_cameras_resolution():
    from PIL import Image

    solve, template, _ = _scene(n_views=3, image_size=(300, 300))
    images = np.random.default_rng(0).integers(0, 255, (3, 64, 64, 3), dtype=np.uint8)
    frames = FakeArtifact({"images": images})
    res = TemplateMesh().run({"solve": solve, "template": template, "frames": frames}, TemplateMeshParams())
    named = [
        line.split()[-1]
        for line in res.files["cameras/images.txt"].decode().splitlines()
        if line and not line.startswith("#") and line.split()[-1].endswith(".jpg")
    ]
    assert named == ["view_000.jpg", "view_001.jpg", "view_002.jpg"]
    for i, name in enumerate(named):
        img = Image.open(io.BytesIO(res.files[f"images/{name}"]))
        assert img.size == (300, 300) and img.format == "JPEG"  # the geometry resolution the intrinsics belong to
        small = np.asarray(img.resize((64, 64), Image.Resampling.BILINEAR), dtype=np.float64)
        assert np.abs(small - images[i]).mean() < 40  # the same picture
