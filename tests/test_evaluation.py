"""vggtface.evaluation: exact point-to-surface distances, similarity alignment, chamfer, ICP,
and evaluate() on mesh files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vggtface.evaluation import (
    chamfer_mm,
    closest_point_on_triangles,
    closest_points_on_mesh,
    evaluate,
    flipped_faces,
    icp_align,
    per_vertex_error_mm,
    similarity_align,
    similarity_transform,
)
from vggtface.errors import UserError
from vggtface.plugins.mesh.mesh_files import obj_bytes, ply_bytes
from vggtface.plugins.mesh.template_mesh import remove_vertices
from vggtface.plugins.template.procedural import ProceduralParams, ProceduralTemplate
from vggtface.plugins.template.subdivide import subdivide


@pytest.fixture(scope="module")
def face():
    t = ProceduralTemplate().run({}, ProceduralParams(subdivision=0))
    return {k: np.asarray(v) for k, v in t.arrays.items()}


def _similar(points, seed=0, scale=2.5):
    r = Rotation.from_rotvec(np.random.default_rng(seed).normal(size=3) * 0.7).as_matrix()
    return scale * np.asarray(points, np.float64) @ r.T + np.array([0.3, -1.0, 2.0])


def test_closest_point_on_triangle_regions():
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    p = np.array([[0.2, 0.2, 1.0], [-1, -1, 0], [2, -0.5, 0], [0.5, -1, 3], [1, 1, 0], [-1, 0.5, 0]])
    want = np.array([[0.2, 0.2, 0], [0, 0, 0], [1, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0]])
    n = len(p)
    got = closest_point_on_triangles(p, np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1)))
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_closest_points_on_mesh_equals_brute_force(face):
    v, f = face["vertices"].astype(np.float64), face["faces"]
    rng = np.random.default_rng(3)
    p = v[rng.integers(0, len(v), 200)] + rng.normal(0, 0.02, (200, 3))
    _, d, _ = closest_points_on_mesh(p, v, f)
    tri = v[f]
    pp = np.repeat(p, len(f), axis=0)
    tt = np.tile(tri, (len(p), 1, 1))
    brute = np.linalg.norm(closest_point_on_triangles(pp, tt[:, 0], tt[:, 1], tt[:, 2]) - pp, axis=1)
    np.testing.assert_allclose(d, brute.reshape(len(p), len(f)).min(axis=1), atol=1e-12)


def test_similarity_align_and_per_vertex_error(face):
    gt = face["vertices"].astype(np.float64)
    pred = _similar(gt)
    np.testing.assert_allclose(similarity_align(pred, gt), gt, atol=1e-9)
    s, r, t = similarity_transform(pred, gt)
    assert np.isclose(s, 1 / 2.5) and np.isclose(np.linalg.det(r), 1.0)
    assert per_vertex_error_mm(pred, gt).max() < 1e-6
    offset = np.zeros_like(gt)
    offset[:, 2] = 0.001 * np.where(np.arange(len(gt)) % 2 == 0, 1.0, -1.0)  # +-1 mm, zero mean
    err = per_vertex_error_mm(_similar(gt + offset), gt)
    np.testing.assert_allclose(err.mean(), 1.0, atol=0.05)
    np.testing.assert_allclose(per_vertex_error_mm(gt + offset, gt, align=False), 1.0)
    np.testing.assert_allclose(per_vertex_error_mm(gt + offset, gt, align=False, gt_unit_m=0.01), 0.01)


def test_chamfer_of_parallel_planes_is_the_offset():
    xs, ys = np.meshgrid(np.linspace(0, 0.1, 11), np.linspace(0, 0.1, 11))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(121)], axis=1)
    idx = np.arange(121).reshape(11, 11)
    q = np.stack([idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()], axis=1)
    f = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    c = chamfer_mm(v + [0, 0, 0.002], f, v, f, samples=2000)
    assert all(isinstance(x, float) for x in c.values())
    for side in ("pred_to_gt", "gt_to_pred"):
        np.testing.assert_allclose([c[f"{side}_mean"], c[f"{side}_median"], c[f"{side}_max"]], 2.0, atol=1e-9)
        assert c[f"{side}_std"] < 1e-9
    np.testing.assert_allclose([c["mean"], c["median"]], 2.0, atol=1e-9)
    assert c["std"] < 1e-9
    # a plane against a tilted copy: pred -> gt distances grow linearly along x (0..10 mm)
    tilt = v.copy()
    tilt[:, 2] = 0.1 * v[:, 0]
    d = chamfer_mm(tilt, f, v, f, samples=4000)
    np.testing.assert_allclose(d["pred_to_gt_mean"], 5.0, rtol=0.03)  # mean of 0.1 x over x in [0, 0.1] m


def test_icp_recovers_a_similarity_without_correspondences(face):
    v, f = face["vertices"].astype(np.float64), face["faces"]
    fine_v, fine_f, _, _ = subdivide(v, f, (), 1)  # same surface, other vertices
    pred = _similar(fine_v, seed=5, scale=3.0)
    aligned, (s, r, t), rms = icp_align(pred, v, f)
    assert rms < 1e-5 and np.isclose(s, 1 / 3.0, rtol=1e-3)  # 10 um on a 15 cm face
    np.testing.assert_allclose(aligned, fine_v, atol=1e-4)


def test_evaluate_files_index_uv_and_icp(face, tmp_path):
    v, f, uv = face["vertices"].astype(np.float64), face["faces"], face["uvs"]
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f, uv))
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.0005, v.shape)  # 0.5 mm per axis
    pred = _similar(v + noise)
    kept, kf = remove_vertices(f, len(v), face["regions/mouth_interior"])
    (tmp_path / "full.obj").write_bytes(obj_bytes(pred, f, uv))
    (tmp_path / "cut.obj").write_bytes(obj_bytes(pred[kept], kf, uv[kept]))
    np.savez(tmp_path / "nouv.npz", vertices=subdivide(_similar(v, 2, 0.5), f, (), 1)[0], faces=subdivide(v, f, (), 1)[1])

    full = evaluate(tmp_path / "full.obj", tmp_path / "gt.ply", samples=4000)
    json.dumps(full)  # flat and serialisable, as `vggtface eval --json` writes it
    assert full["correspondence"] == "index" and full["n_matched"] == len(v)
    np.testing.assert_allclose(full["scale"], 1 / 2.5, rtol=1e-3)
    expected = per_vertex_error_mm(v + noise, v)
    np.testing.assert_allclose(full["per_vertex_mean_mm"], expected.mean(), rtol=1e-4)
    np.testing.assert_allclose(full["per_vertex_median_mm"], np.median(expected), rtol=1e-4)
    np.testing.assert_allclose(full["per_vertex_std_mm"], expected.std(), rtol=1e-3)
    assert 0.6 < full["per_vertex_mean_mm"] < 1.0  # about 0.8 mm for 0.5 mm per axis
    assert full["chamfer_mean_mm"] < full["per_vertex_mean_mm"]  # chamfer ignores tangential error

    cut = evaluate(tmp_path / "cut.obj", tmp_path / "gt.ply", samples=4000, return_errors=True)
    assert cut["correspondence"] == "uv" and cut["n_matched"] == len(kept)
    np.testing.assert_allclose(cut["per_vertex_errors_mm"], per_vertex_error_mm(v[kept] + noise[kept], v[kept]), atol=2e-3)
    assert cut["chamfer_gt_to_pred_max_mm"] < 5.0  # the removed mouth is not counted as missing

    given = evaluate(tmp_path / "cut.obj", tmp_path / "gt.ply", pred_indices=kept, samples=4000)
    assert given["correspondence"] == "given"
    np.testing.assert_allclose(given["per_vertex_mean_mm"], cut["per_vertex_mean_mm"], rtol=1e-9)
    with pytest.raises(UserError, match=f"must be {len(kept)} indices"):
        evaluate(tmp_path / "cut.obj", tmp_path / "gt.ply", pred_indices=kept[:-1])

    icp = evaluate(tmp_path / "nouv.npz", tmp_path / "gt.ply", samples=4000)
    assert icp["correspondence"] == "icp" and "per_vertex_mean_mm" not in icp
    assert icp["icp_rms_mm"] < 1e-3 and icp["chamfer_mean_mm"] < 1e-3


def test_flipped_faces_are_the_faces_a_fold_turns_over(face, tmp_path):
    """An interior vertex dragged past a neighbour of its 1-ring folds its fan: only faces of
    that fan flip, a similarity flips none, and the file evaluation reports their share."""
    v, f, uv = face["vertices"].astype(np.float64), face["faces"], face["uvs"]
    assert not flipped_faces(v, v, f).any()
    assert not flipped_faces(_similar(v), _similar(v), f).any()
    counts = np.bincount(f.ravel(), minlength=len(v))
    interior = np.flatnonzero(counts == 6)
    j = int(interior[len(interior) // 2])
    fan = np.flatnonzero((f == j).any(1))
    k = int(next(x for x in f[fan[0]] if x != j))
    folded = v.copy()
    folded[j] = v[j] + 2.5 * (v[k] - v[j])
    got = flipped_faces(folded, v, f)
    assert 1 <= got.sum() < len(fan) and set(np.flatnonzero(got)) <= set(fan)
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f, uv))
    (tmp_path / "folded.obj").write_bytes(obj_bytes(_similar(folded), f, uv))
    row = evaluate(tmp_path / "folded.obj", tmp_path / "gt.ply", samples=2000)
    assert row["flipped_faces_percent"] == pytest.approx(100.0 * got.sum() / len(f))


def test_evaluate_user_errors(face, tmp_path):
    v, f, uv = face["vertices"], face["faces"], face["uvs"]
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f, uv))
    with pytest.raises(UserError, match="does not exist"):
        evaluate(tmp_path / "missing.ply", tmp_path / "gt.ply")
    with pytest.raises(UserError, match="Unknown correspondence"):
        evaluate(tmp_path / "gt.ply", tmp_path / "gt.ply", correspondence="magic")
    kept, kf = remove_vertices(f, len(v), face["regions/mouth_interior"])
    (tmp_path / "cut.ply").write_bytes(ply_bytes(v[kept], kf))
    with pytest.raises(UserError, match="equal vertex counts"):
        evaluate(tmp_path / "cut.ply", tmp_path / "gt.ply", correspondence="index")
    with pytest.raises(UserError, match="do not all match"):
        evaluate(tmp_path / "cut.ply", tmp_path / "gt.ply", correspondence="uv")


def test_evaluate_reads_kept_from_the_mesh_artifact(face, tmp_path):
    import zarr

    v, f = face["vertices"].astype(np.float64), face["faces"]
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f))  # no UVs: only the artifact can match
    kept, kf = remove_vertices(f, len(v), face["regions/mouth_interior"])
    store = tmp_path / "ws" / "mesh" / "0123abcd.zarr"
    group = zarr.open_group(str(store), mode="w")
    group.create_array("kept", data=kept)
    (store / "files").mkdir()
    (store / "files" / "mesh.ply").write_bytes(ply_bytes(_similar(v[kept]), kf))
    res = evaluate(store / "files" / "mesh.ply", tmp_path / "gt.ply", samples=2000)
    assert res["correspondence"] == "kept" and res["n_matched"] == len(kept)
    assert res["per_vertex_max_mm"] < 1e-3
    (tmp_path / "loose.ply").write_bytes(ply_bytes(v[kept], kf))
    with pytest.raises(UserError, match="not a mesh file inside a mesh artifact"):
        evaluate(tmp_path / "loose.ply", tmp_path / "gt.ply", correspondence="kept")
