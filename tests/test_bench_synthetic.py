"""`vggtface bench synthetic --quick`: the table and the JSON rows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest


def test_bench_quick_writes_rows_and_orders_the_solvers(tmp_path, capsys):
    from vggtface.bench.synthetic import main

    out = tmp_path / "rows.json"
    assert (
        main(["--quick", "--solvers", "none", "ceres-ba", "ceres-topba", "--json", str(out), "--samples", "3000"]) == 0
    )
    table = capsys.readouterr().out
    assert "| case" in table and "ceres-topba" in table
    rows = json.loads(out.read_text())
    assert {r["solver"] for r in rows} == {"none", "ceres-ba", "ceres-topba"}
    noisy = {r["solver"]: r for r in rows if r["case"] == "quick-noisy"}
    assert (
        noisy["ceres-topba"]["chamfer_mean_mm"]
        < noisy["ceres-ba"]["chamfer_mean_mm"]
        < noisy["none"]["chamfer_mean_mm"]
    )
    for r in rows:
        assert r["seconds"] >= 0 and r["per_vertex_mm"] >= 0 and "rmse_px" in r


def test_bench_rejects_unknown_cases(tmp_path, capsys):
    from vggtface.bench.synthetic import main

    assert main(["--cases", "nope", "--workdir", str(tmp_path)]) == 2
    assert "unknown case" in capsys.readouterr().err


def test_evaluate_points_reports_each_vertex_group_inside_and_outside():
    import numpy as np

    from vggtface.bench.synthetic import evaluate_points
    from vggtface.plugins.template.procedural import face_surface

    verts, faces = face_surface()[:2]
    gt = np.asarray(verts, dtype=np.float64)
    group = np.zeros(len(gt), bool)
    group[:40] = True
    moved = gt.copy()
    moved[group, 2] += 0.002  # 2 mm along z inside the group only
    keep = np.ones(len(gt), bool)
    row = evaluate_points(moved, gt, np.asarray(faces), keep, {"g": group}, samples=2000)
    assert row["g_vertices"] == 40
    # the similarity fit spreads the offset a little; the group keeps nearly all of it
    assert 1.6 < row["g_per_vertex_mm"] < 2.05
    assert row["g_rest_per_vertex_mm"] < 0.25


def test_topba_fills_a_cheek_patch_only_one_view_sees(shared, tmp_path):
    """The issue's target on FLAME: vertices seen by fewer than two views within 1.5x of the
    rest with TopBA, far better than the w/o-Laplacian ablation leaves them."""
    from vggtface.bench.synthetic import build_case, run_solver

    ply = shared("data", "flame_face", "flame_face_template.ply")
    problem, gt, faces, keep, info = build_case("typical-16-occluded", tmp_path, str(ply), 0, "min-reprojection")
    assert info["occluded_vertices"] > 80
    topba = run_solver("ceres-topba", problem, gt, faces, keep, 5000, {})
    ba = run_solver("ceres-ba", problem, gt, faces, keep, 5000, {})
    assert topba["unseen2_vertices"] > 80
    assert topba["unseen2_per_vertex_mm"] <= 1.5 * topba["unseen2_rest_per_vertex_mm"]
    assert topba["unseen2_per_vertex_mm"] < 0.7 * ba["unseen2_per_vertex_mm"]
    assert topba["chamfer_mean_mm"] < ba["chamfer_mean_mm"]
    # the reference scheme's problem: the official tracks (the blend), the same visibility and candidates
    import numpy as np

    from vggtface.bench.synthetic import REFERENCE_TRACKS

    reference = build_case("typical-16-occluded", tmp_path, str(ply), 0, "min-reprojection", REFERENCE_TRACKS)[0]
    # the default's visibility rule keeps more of each view than the reference's 70th percentile
    assert problem.visible.sum() > 1.1 * reference.visible.sum()
    rule = {k: REFERENCE_TRACKS[k] for k in ("percentile", "max_distance_factor", "candidate_k")}
    same_rule = build_case("typical-16-occluded", tmp_path, str(ply), 0, "min-reprojection", rule)[0]
    np.testing.assert_array_equal(reference.visible, same_rule.visible)
    np.testing.assert_array_equal(reference.candidates, same_rule.candidates)
    shift = np.linalg.norm(reference.tracks - same_rule.tracks, axis=-1)[same_rule.visible]
    assert 0.01 < np.median(shift) < 1.0  # sub-pixel: the fit moves the tracks, not the matches


def test_sparse_groups_and_their_rings_stay_inside_the_evaluated_vertices():
    import numpy as np

    from vggtface.bench.synthetic import sparse_groups
    from vggtface.plugins.solve.laplacian import adjacency
    from tests.helpers import solve_case

    problem = solve_case(views=8, rows=14, cols=12, seed=2).problem
    visible = problem.visible.copy()
    visible[1:, 40] = False  # vertex 40: one view left
    visible[:, 41] = False  # vertex 41: none
    problem = problem.with_(visible=visible)
    keep = np.ones(problem.num_points, bool)
    keep[41] = False
    groups = sparse_groups(problem, keep)
    expected = (visible.sum(0) < 2) & keep
    np.testing.assert_array_equal(groups["unseen2"], expected)
    assert groups["unseen2"][40] and not groups["unseen2"][41]
    adj = adjacency(problem.faces, problem.num_points)
    ring = (adj @ expected.astype(float) > 0) & ~expected & keep
    np.testing.assert_array_equal(groups["unseen2_ring"], ring)
    assert not (groups["gated2_ring"] & groups["gated2"]).any() and not groups["gated2_ring"][~keep].any()


def test_family_summary_ratios_and_the_worst_family_choice():
    from vggtface.bench.synthetic import choose, family_summary

    def row(fam, case, solver, ch, pv=1.0, flipped=0.0):
        return {
            "family": fam,
            "case": case,
            "solver": solver,
            "chamfer_mean_mm": ch,
            "per_vertex_mm": pv,
            "seconds": 1.0,
            "flipped_percent": flipped,
        }

    rows = [
        row("a", "x", "alternating", 1.0),
        row("a", "y", "alternating", 2.0),
        row("b", "x", "alternating", 1.0),
        row("a", "x", "s1", 0.5),
        row("a", "y", "s1", 1.0),
        row("b", "x", "s1", 1.2),  # great on a, bad on b
        row("a", "x", "s2", 0.8, 0.5, 1.0),
        row("a", "y", "s2", 1.6, 1.5, 3.0),
        row("b", "x", "s2", 0.9),  # even
    ]
    summary = {(r["family"], r["solver"]): r for r in family_summary(rows)}
    assert summary[("a", "s1")]["ratio_mean"] == pytest.approx(0.5)
    assert summary[("b", "s1")]["ratio_worst"] == pytest.approx(1.2)
    assert summary[("all", "s2")]["ratio_mean"] == pytest.approx((0.8 + 0.8 + 0.9) / 3)
    # per-vertex and flipped faces beside the chamfer: mean and worst case
    a2 = summary[("a", "s2")]
    assert a2["per_vertex_ratio"] == pytest.approx(1.0) and a2["per_vertex_ratio_worst"] == pytest.approx(1.5)
    assert a2["flipped_percent"] == pytest.approx(2.0)
    assert summary[("all", "s2")]["flipped_percent_worst"] == pytest.approx(3.0)
    assert a2["flipped_smooth_percent_worst"] is None  # rows without the truth's folds
    for i, smooth_share in ((6, 1.0), (7, 0.5), (8, 0.0)):
        rows[i]["flipped_smooth_percent"] = smooth_share
    again = {(r["family"], r["solver"]): r for r in family_summary(rows)}
    assert again[("a", "s2")]["flipped_smooth_percent_worst"] == pytest.approx(1.0)
    # s1 has the better mean over all cases, s2 the better worst family: the choice is s2
    assert summary[("all", "s1")]["ratio_mean"] < summary[("all", "s2")]["ratio_mean"]
    assert choose(list(summary.values()), ["a", "b"]) == "s2"
    from vggtface.bench.synthetic import format_targets

    table = format_targets(list(summary.values()), "s1").splitlines()[2:]
    lines = {line.split(" | ")[0].strip("| "): line for line in table}
    assert set(lines) == {"a", "b", "all"}
    # s1 on a: 0.5x mean and worst case, no flipped face, no warning pass; per-vertex 1.0x does not
    assert lines["a"].count(" ok") == 4 and lines["a"].count(" NO") == 1 and "1.000 NO" in lines["a"]
    assert "1.200 NO" in lines["b"]

    assert choose(list(summary.values()), ["a"]) == "s1"


def test_bench_refuses_a_set_that_no_solver_of_the_run_would_read(tmp_path, capsys):
    """A misspelt or misplaced --set would otherwise bench the defaults under the change's name."""
    from vggtface.bench.synthetic import check_overrides, main

    assert main(["--quick", "--solvers", "ceres-topba", "--set", "solve.tolerance=1e-3"]) == 2
    assert "'solve' is not a solver of this run (ceres-topba)" in capsys.readouterr().err
    assert main(["--quick", "--solvers", "ceres-topba", "--set", "ceres-topba.tolrance=1e-3"]) == 2
    assert "ceres-topba has no parameter 'tolrance'" in capsys.readouterr().err
    assert check_overrides({"ceres-topba": {"tolerance": 1e-3}, "tracks": {"fit": "idw"}}, ["ceres-topba"]) is None
    assert check_overrides({"topba-paper": {"lam": 0.2}}, ["topba-paper"]) is None
    assert "no parameter 'kk'" in check_overrides({"tracks": {"kk": 6}}, ["ceres-topba"])


def test_bench_removes_its_temporary_workdir_and_checks_values_first(tmp_path, monkeypatch, capsys):
    """Without --workdir the captures and workspaces go to a temporary folder, removed at the end."""
    import tempfile

    from vggtface.bench import synthetic

    made = tmp_path / "vggtface-bench-x"

    def mkdtemp(prefix=""):
        made.mkdir()
        return str(made)

    quick = next(iter(synthetic.quick_cases().values()))

    def build_case(name, workdir, *args):  # the preparation writes its captures into the workdir
        (Path(workdir) / name).mkdir()
        (Path(workdir) / name / "synthetic.npz").write_bytes(b"\0" * 4096)
        return quick

    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
    monkeypatch.setattr(synthetic, "build_case", build_case)
    case = next(iter(synthetic.CASES))
    assert synthetic.main(["--family", "classic", "--cases", case, "--solvers", "none", "--samples", "500"]) == 0
    assert f"preparing classic/{case} in {made}" in capsys.readouterr().err and not made.exists()
    assert synthetic.main(["--family", "classic", "--solvers", "ceres-topba", "--set", "ceres-topba.lam=-1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("--set ceres-topba.lam=-1: Input should be greater than or equal to 0")
    assert "preparing" not in err
    assert not made.exists()  # refused before the temporary folder was made


def test_a_cached_family_capture_of_other_magnitudes_or_generator_is_stale(tmp_path):
    """A capture cached by an earlier version of a family must not be benched as the current one."""
    import json

    from vggtface.bench.synthetic import OWN_CAPTURES, _magnitudes, _stale

    def cached(name, **info):
        d = tmp_path / name
        d.mkdir()
        (d / "capture.json").write_text(json.dumps(info))
        return d

    assert not _stale(cached("a", magnitudes=_magnitudes("blobs", "typical")), "blobs", "typical")
    assert _stale(cached("b", magnitudes=_magnitudes("blobs", "hard")), "blobs", "typical")
    assert _stale(tmp_path / "missing", "bend", "typical")
    current = OWN_CAPTURES["selfie"][3]
    assert not _stale(cached("c", magnitudes=_magnitudes("selfie", "typical"), generator=current), "selfie", "typical")
    assert _stale(cached("d", magnitudes=_magnitudes("selfie", "typical"), generator="selfie/0"), "selfie", "typical")


def test_the_bench_finds_solvers_through_the_registry(monkeypatch):
    """Any registered solve plugin with ``solve(problem, params)`` is benched by its name; one
    without it is refused, naming it."""
    from vggtface import registry
    from vggtface.bench.synthetic import quick_cases, run_solver
    from vggtface.plugin import Plugin
    from vggtface.plugins.solve.none import NoSolve

    class Renamed(NoSolve):
        name = "none-again"

    class RunOnly(Plugin):
        stage, name = "solve", "run-only"

    monkeypatch.setitem(registry._LOCAL, ("solve", "none-again"), Renamed)
    monkeypatch.setitem(registry._LOCAL, ("solve", "run-only"), RunOnly)
    problem, truth, faces, keep, _ = quick_cases()["quick-noisy"]
    timing = {"solver", "seconds", "cpu_seconds"}
    want = {k: v for k, v in run_solver("none", problem, truth, faces, keep, 2000, {}).items() if k not in timing}
    got = {k: v for k, v in run_solver("none-again", problem, truth, faces, keep, 2000, {}).items() if k not in timing}
    assert got == want and want["per_vertex_mm"] > 0
    with pytest.raises(SystemExit, match="'run-only' has no solve"):
        run_solver("run-only", problem, truth, faces, keep, 2000, {})
    with pytest.raises(SystemExit, match="unknown solver 'nope'; choose from .*ceres-topba"):
        run_solver("nope", problem, truth, faces, keep, 2000, {})


def test_bench_uv_overrides_reach_the_layout_families_only():
    """--set uv.mask=... benches a mask method on the families read through uv=folder (the fallback mask's cost)."""
    from vggtface.bench.synthetic import check_overrides

    assert check_overrides({"uv": {"mask": "none"}}, ["ceres-topba"], ("bend", "drift")) is None
    assert "no parameter 'mask_kind'" in check_overrides({"uv": {"mask_kind": "none"}}, ["ceres-topba"], ("bend",))
    why = check_overrides({"uv": {"mask": "none"}}, ["ceres-topba"], ("classic", "bend"))
    assert "the classic family's UV comes from the oracle" in why


def test_the_bench_counts_the_flips_where_the_truth_itself_is_folded():
    """A ground truth with a fold: a smooth solution is flipped against it there, and the row says that those flips
    are the truth's folds; a fold of the solution where the truth is smooth is not counted among them."""
    from vggtface.bench.synthetic import evaluate_points
    from vggtface.demo import load_template_arrays

    a = load_template_arrays({"plugin": "procedural", "spacing": 0.01})
    v, f = a["vertices"].astype(np.float64), a["faces"].astype(np.int64)
    keep = np.ones(len(v), bool)
    counts = np.bincount(f.ravel(), minlength=len(v))
    inner = np.flatnonzero(counts == 6)
    j, m = int(inner[len(inner) // 3]), int(inner[2 * len(inner) // 3])

    def fold(x, i):
        out = x.copy()
        k = int(next(y for y in f[(f == i).any(1)][0] if y != i))
        out[i] = x[i] + 2.5 * (x[k] - x[i])
        return out

    truth = fold(v, j)
    smooth = evaluate_points(v, truth, f, keep, {}, 2000, template=v)
    assert smooth["flipped_percent"] > 0
    assert smooth["flipped_truth_folded_percent"] == pytest.approx(smooth["flipped_percent"])
    assert smooth["flipped_smooth_percent"] == 0.0
    both = evaluate_points(fold(v, m), truth, f, keep, {}, 2000, template=v)
    assert both["flipped_percent"] > both["flipped_truth_folded_percent"] == pytest.approx(
        smooth["flipped_truth_folded_percent"]
    )
    folded = both["flipped_truth_folded_percent"]
    assert both["flipped_smooth_percent"] == pytest.approx(both["flipped_percent"] - folded)
    assert "flipped_truth_turned_percent" not in evaluate_points(v, truth, f, keep, {}, 2000)


def test_the_bench_counts_the_flips_where_the_truth_turns_a_patch_over_against_the_template():
    """A ground truth whose disc of faces is mirrored within the surface: inside the disc its faces point against the
    template's and against no neighbour's, so only the disc's border is folded. A solution that keeps the
    template's side is flipped on the whole disc, and the row puts every such flip at the truth's door."""
    from vggtface.bench.synthetic import evaluate_points
    from vggtface.demo import load_template_arrays
    from vggtface.geometry import vertex_normals

    a = load_template_arrays({"plugin": "procedural", "spacing": 0.01})
    v, f = a["vertices"].astype(np.float64), a["faces"].astype(np.int64)
    keep = np.ones(len(v), bool)
    centre = int(np.argmin(np.linalg.norm(v[:, :2] - v[:, :2].mean(0), axis=1)))
    normal = vertex_normals(v, f)[centre]
    side = np.cross(normal, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    disc = np.linalg.norm(v - v[centre], axis=1) < 0.035
    truth = v.copy()
    across = (v[disc] - v[centre]) @ side
    truth[disc] -= 2.0 * across[:, None] * side  # mirrored about the plane through the centre, across the surface
    row = evaluate_points(v, truth, f, keep, {}, 2000, template=v)
    assert row["flipped_percent"] > 2.0
    assert row["flipped_truth_turned_percent"] == pytest.approx(row["flipped_percent"])
    assert row["flipped_truth_folded_percent"] < 0.7 * row["flipped_percent"]  # the border alone
    assert row["flipped_smooth_percent"] == 0.0
    # without the template, the disc's inside counts as smooth
    assert evaluate_points(v, truth, f, keep, {}, 2000)["flipped_smooth_percent"] > 0.3 * row["flipped_percent"]


def test_bench_geometry_overrides_reach_the_classic_family_alone():
    """--set geometry.scene_warp=false benches the classic family without the backbone's scene warp; the layout
    families' geometry is a file, and the level and seed are the cases' own."""
    from vggtface.bench.synthetic import check_overrides

    assert check_overrides({"geometry": {"scene_warp": False}}, ["ceres-topba"], ("classic",)) is None
    assert "run it with --family classic alone" in check_overrides(
        {"geometry": {"scene_warp": False}}, ["ceres-topba"], ("classic", "bend")
    )
    assert "run it with --family classic alone" in check_overrides({"geometry": {"scene_warp": False}}, ["none"], ())
    assert "the bench sets it for each case" in check_overrides({"geometry": {"level": "low"}}, ["none"], ("classic",))
    assert "no parameter 'warp'" in check_overrides({"geometry": {"warp": False}}, ["none"], ("classic",))


def test_the_bench_counts_the_mesh_stages_fold_warning_on_the_evaluated_faces():
    """A fold inside the evaluated vertices is the mesh stage's warning; the same fold among vertices left out
    of the evaluation (the mouth interior) is not counted; the template itself has none."""
    from vggtface.bench.synthetic import family_summary, fold_warning
    from vggtface.demo import load_template_arrays

    a = load_template_arrays({"plugin": "procedural", "spacing": 0.01})
    v, f = a["vertices"].astype(np.float64), a["faces"].astype(np.int64)
    centre = int(np.argmin(np.linalg.norm(v - v.mean(0), axis=1)))
    ring = f[(f == centre).any(1)]
    bad = v.copy()
    bad[centre] = v[centre] + 4.0 * (v[[x for x in ring.ravel() if x != centre][0]] - v[centre])
    keep = np.ones(len(v), bool)
    assert not fold_warning(v * 1.5, f, keep, v)
    assert fold_warning(bad, f, keep, v)
    keep[np.unique(ring)] = False
    assert not fold_warning(bad, f, keep, v)
    rows = [
        {
            "family": "a",
            "case": c,
            "solver": s,
            "chamfer_mean_mm": 1.0,
            "per_vertex_mm": 1.0,
            "seconds": 1.0,
            "flipped_percent": 0.0,
            "fold_warning": s == "s" and c == "x",
        }
        for c in "xy"
        for s in ("alternating", "s")
    ]
    summary = {(r["family"], r["solver"]): r for r in family_summary(rows)}
    assert summary[("a", "s")]["fold_warned"] == 1 and summary[("a", "alternating")]["fold_warned"] == 0


def test_the_held_out_family_runs_only_when_named(tmp_path, monkeypatch, capsys):
    """A run without --family covers every family but the held-out one (no choice sees it); naming it runs it;
    a cached phone capture of another generator version is written again."""
    import json

    from vggtface.bench import synthetic
    from vggtface.synth.phone import GENERATOR

    assert synthetic.HELD_OUT == "phone" and "phone" in synthetic.FAMILIES
    assert synthetic.HELD_OUT not in synthetic.CHOICE_FAMILIES and "rig" in synthetic.CHOICE_FAMILIES
    quick = next(iter(synthetic.quick_cases().values()))
    prepared = []

    def build_family_case(family, name, *args):
        prepared.append(family)
        return quick

    monkeypatch.setattr(synthetic, "build_family_case", build_family_case)
    args = ["--cases", "typical-4", "--solvers", "none", "--samples", "300", "--workdir", str(tmp_path)]
    assert synthetic.main(args) == 0
    assert prepared == ["selfie", "rig"]
    prepared.clear()
    assert synthetic.main([*args, "--family", "phone"]) == 0
    assert prepared == ["phone"]
    capsys.readouterr()

    d = tmp_path / "cached"
    d.mkdir()
    magnitudes = synthetic._magnitudes("phone", "hard")
    (d / "capture.json").write_text(json.dumps({"magnitudes": magnitudes, "generator": GENERATOR}))
    assert not synthetic._stale(d, "phone", "hard") and synthetic._stale(d, "phone", "typical")
    (d / "capture.json").write_text(json.dumps({"magnitudes": magnitudes, "generator": "phone/0"}))
    assert synthetic._stale(d, "phone", "hard")
