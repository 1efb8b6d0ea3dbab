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
    folded_faces,
    icp_align,
    per_vertex_error_mm,
    similarity_align,
    similarity_transform,
)
from vggtface.errors import UserError
from vggtface.objio import obj_bytes
from vggtface.plyio import ply_bytes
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
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f, uvs=uv))
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.0005, v.shape)  # 0.5 mm per axis
    pred = _similar(v + noise)
    kept, kf = remove_vertices(f, len(v), face["regions/mouth_interior"])
    (tmp_path / "full.obj").write_bytes(obj_bytes(pred, f, uv))
    (tmp_path / "cut.obj").write_bytes(obj_bytes(pred[kept], kf, uv[kept]))
    np.savez(
        tmp_path / "nouv.npz", vertices=subdivide(_similar(v, 2, 0.5), f, (), 1)[0], faces=subdivide(v, f, (), 1)[1]
    )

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
    np.testing.assert_allclose(
        cut["per_vertex_errors_mm"], per_vertex_error_mm(v[kept] + noise[kept], v[kept]), atol=2e-3
    )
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
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f, uvs=uv))
    (tmp_path / "folded.obj").write_bytes(obj_bytes(_similar(folded), f, uv))
    row = evaluate(tmp_path / "folded.obj", tmp_path / "gt.ply", samples=2000)
    assert row["flipped_faces_percent"] == pytest.approx(100.0 * got.sum() / len(f))
    assert row["flipped_faces_gt_folded_percent"] == 0.0  # the ground truth is smooth: every flip is the mesh's
    (tmp_path / "gt_folded.ply").write_bytes(ply_bytes(folded, f, uvs=uv))
    (tmp_path / "smooth.obj").write_bytes(obj_bytes(_similar(v), f, uv))
    row = evaluate(tmp_path / "smooth.obj", tmp_path / "gt_folded.ply", samples=2000)
    assert row["flipped_faces_percent"] > 0.0
    assert row["flipped_faces_gt_folded_percent"] == pytest.approx(row["flipped_faces_percent"])


def test_folded_faces_are_the_faces_turned_against_an_edge_neighbour(face):
    """A smooth surface folds nowhere; a vertex dragged past a neighbour turns faces of its fan and their edge
    neighbours' pairs, and nothing far away; a surface that is flipped as a whole is not folded."""
    v, f = face["vertices"].astype(np.float64), face["faces"]
    assert not folded_faces(v, f).any() and not folded_faces(_similar(v), f[:, ::-1]).any()
    counts = np.bincount(f.ravel(), minlength=len(v))
    j = int(np.flatnonzero(counts == 6)[len(np.flatnonzero(counts == 6)) // 2])
    fan = np.flatnonzero((f == j).any(1))
    k = int(next(x for x in f[fan[0]] if x != j))
    bent = v.copy()
    bent[j] = v[j] + 2.5 * (v[k] - v[j])
    got = folded_faces(bent, f)
    near = np.flatnonzero(np.isin(f, f[fan].ravel()).any(1))  # the fan and the faces sharing a vertex with it
    assert got[fan].any() and set(np.flatnonzero(got)) <= set(near)
    assert set(np.flatnonzero(flipped_faces(bent, v, f))) <= set(np.flatnonzero(got))


def test_evaluate_user_errors(face, tmp_path):
    v, f, uv = face["vertices"], face["faces"], face["uvs"]
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f, uvs=uv))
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


def _store(root, kept, vertices, faces, n_removed=None, template=None):
    """A hand-made mesh store (<root>/mesh/<fp>.zarr) holding ``kept`` and files/mesh.ply."""
    import zarr

    store = root / "mesh" / "0123abcd.zarr"
    group = zarr.open_group(str(store), mode="w")
    group.create_array("kept", data=np.asarray(kept, dtype=np.int32))
    if n_removed is not None:
        group.attrs.update({"n_removed_vertices": int(n_removed), "inputs": {"template": template or "t" * 16}})
    (store / "files").mkdir(parents=True)
    (store / "files" / "mesh.ply").write_bytes(ply_bytes(vertices, faces))
    return store / "files" / "mesh.ply"


def _scan(v, f, seed=3):
    """The surface subdivided once with its vertices shuffled: other vertices, another count."""
    fv, ff, _, _ = subdivide(v, f, (), 1)
    order = np.random.default_rng(seed).permutation(len(fv))
    return fv[order], np.argsort(order)[ff]


def test_kept_pairs_only_a_ground_truth_of_the_template_topology(face, tmp_path):
    """A store's kept indices lie inside a scan's vertex range; the faces tell it is no template
    copy, so eval aligns by ICP, as it does for the same mesh copied out of the store."""
    v, f = face["vertices"].astype(np.float64), face["faces"]
    kept, kf = remove_vertices(f, len(v), face["regions/mouth_interior"])
    pred = _similar(v[kept], seed=4, scale=1.0)
    inside = _store(tmp_path / "ws", kept, pred, kf, n_removed=len(v) - len(kept))
    (tmp_path / "copied.ply").write_bytes(ply_bytes(pred, kf))
    sv, sf = _scan(v, f)
    (tmp_path / "scan.ply").write_bytes(ply_bytes(sv, sf))
    assert kept.max() < len(sv)  # what fooled the old test of the index range
    a = evaluate(inside, tmp_path / "scan.ply", samples=2000)
    b = evaluate(tmp_path / "copied.ply", tmp_path / "scan.ply", samples=2000)
    assert a["correspondence"] == b["correspondence"] == "icp" and a["n_matched"] == 0
    assert a["chamfer_mean_mm"] == pytest.approx(b["chamfer_mean_mm"], rel=1e-12) and a["chamfer_mean_mm"] < 0.05
    with pytest.raises(UserError, match="do not share the template"):
        evaluate(inside, tmp_path / "scan.ply", correspondence="kept")
    # the template itself: kept pairs the vertices exactly
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f))
    good = evaluate(inside, tmp_path / "gt.ply", samples=2000)
    assert good["correspondence"] == "kept" and good["per_vertex_max_mm"] < 1e-3
    # a ground truth with the template's faces but one vertex more: not the template's count
    (tmp_path / "plus.ply").write_bytes(ply_bytes(np.vstack([v, v[:1]]), f))
    assert evaluate(inside, tmp_path / "plus.ply", samples=2000)["correspondence"] == "icp"


def test_kept_pairs_two_stores_of_the_same_template(face, tmp_path):
    v, f = face["vertices"].astype(np.float64), face["faces"]
    kept, kf = remove_vertices(f, len(v), face["regions/mouth_interior"])
    pred = _store(tmp_path / "a", kept, _similar(v[kept]), kf, n_removed=len(v) - len(kept), template="f" * 16)
    every = np.arange(len(v))  # a ground truth in a store that removed nothing: its own kept
    gt = _store(tmp_path / "b", every, v, f, n_removed=0, template="f" * 16)
    res = evaluate(pred, gt, samples=2000)
    assert res["correspondence"] == "kept" and res["n_matched"] == len(kept) and res["per_vertex_max_mm"] < 1e-3
    other = _store(tmp_path / "c", every, v, f, n_removed=0, template="e" * 16)  # made with another template
    assert evaluate(pred, other, samples=2000)["correspondence"] == "icp"


def test_index_and_uv_need_the_same_faces(face, tmp_path):
    v, f, uv = face["vertices"].astype(np.float64), face["faces"], face["uvs"]
    order = np.random.default_rng(1).permutation(len(v))  # the same count, other vertex order
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v[order], np.argsort(order)[f]))
    (tmp_path / "pred.ply").write_bytes(ply_bytes(_similar(v), f))
    res = evaluate(tmp_path / "pred.ply", tmp_path / "gt.ply", samples=2000)
    assert res["correspondence"] == "icp" and res["chamfer_mean_mm"] < 0.05
    # equal UVs on a subdivided surface (its original vertices keep their UVs): not the same faces
    fv, ff, (fuv,), _ = subdivide(v, f, (uv,), 1)
    (tmp_path / "fine.obj").write_bytes(obj_bytes(fv, ff, fuv))
    (tmp_path / "pred.obj").write_bytes(obj_bytes(_similar(v), f, uv))
    assert evaluate(tmp_path / "pred.obj", tmp_path / "fine.obj", samples=2000)["correspondence"] == "icp"


def test_eval_refuses_non_finite_vertices_a_folder_and_bad_faces(face, tmp_path):
    v, f = face["vertices"].astype(np.float64), face["faces"]
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f))
    bad = v.copy()
    bad[3] = [np.nan, 0, np.inf]
    np.savez(tmp_path / "nan.npz", vertices=bad, faces=f)
    for a, b in (("nan.npz", "gt.ply"), ("gt.ply", "nan.npz")):
        with pytest.raises(UserError, match=r"nan.npz has 1 of \d+ vertices with non-finite coordinates"):
            evaluate(tmp_path / a, tmp_path / b)
    with pytest.raises(UserError, match="is a folder"):
        evaluate(tmp_path / "gt.ply", tmp_path)
    np.savez(tmp_path / "faces.npz", vertices=v, faces=f + len(v))
    with pytest.raises(UserError, match="damaged"):
        evaluate(tmp_path / "faces.npz", tmp_path / "gt.ply")


def test_eval_cli_units_degenerate_meshes_and_json_paths(face, tmp_path):
    """Through the installed CLI: a ground truth in millimetres is warned about as metres and
    measured like the metres one with --gt-unit mm; a surface of zero area and --json paths
    that cannot be written are one sentence each (never a traceback)."""
    from tests.cli_support import installed_all, one_sentence

    v, f = face["vertices"].astype(np.float64), face["faces"]
    (tmp_path / "gt.ply").write_bytes(ply_bytes(v, f))
    (tmp_path / "gt_mm.ply").write_bytes(ply_bytes(v * 1000.0, f))
    (tmp_path / "flat.ply").write_bytes(ply_bytes(v * 0.0, f))
    (tmp_path / "pred.ply").write_bytes(ply_bytes(_similar(v + np.random.default_rng(1).normal(0, 5e-4, v.shape)), f))
    (tmp_path / "afile").write_text("x")
    (tmp_path / "notes.toml").write_text("[solve]\n")
    pred = tmp_path / "pred.ply"
    common = ["eval", pred, "--samples", "2000"]
    metres, as_metres, in_mm, flat, under_file, folder, unit, not_a_mesh = installed_all([
        [*common, "--gt", tmp_path / "gt.ply"],
        [*common, "--gt", tmp_path / "gt_mm.ply"],
        [*common, "--gt", tmp_path / "gt_mm.ply", "--gt-unit", "mm"],
        [*common, "--gt", tmp_path / "flat.ply"],
        [*common, "--gt", tmp_path / "gt.ply", "--json", tmp_path / "afile" / "m.json"],
        [*common, "--gt", tmp_path / "gt.ply", "--json", tmp_path],
        [*common, "--gt", tmp_path / "gt.ply", "--gt-unit", "ft"],
        [*common, "--gt", tmp_path / "notes.toml"],
    ])

    def figure(proc, key):
        assert proc.returncode == 0, proc.stderr
        return float(next(line.split()[1] for line in proc.stdout.splitlines() if line.split()[0] == key))

    assert metres.stderr == "" and in_mm.stderr == ""
    assert "give --gt-unit mm" in as_metres.stderr and as_metres.stderr.startswith("Warning: ")
    assert figure(as_metres, "per_vertex_mean_mm") > 100 * figure(metres, "per_vertex_mean_mm")
    np.testing.assert_allclose(figure(in_mm, "per_vertex_mean_mm"), figure(metres, "per_vertex_mean_mm"), rtol=1e-3)
    one_sentence(flat, "flat.ply has no surface")
    one_sentence(under_file, "--json", "is no existing folder")
    one_sentence(folder, "--json", "that is a folder")
    one_sentence(unit, "--gt-unit ft")
    one_sentence(not_a_mesh, "notes.toml could not be read", "give a mesh file (.ply, .obj, .glb or .npz)")
