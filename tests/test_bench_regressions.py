"""`vggtface bench regressions`: the time check runs a git revision's code beside this code on
one problem."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import solve_case

REPO = Path(__file__).resolve().parents[1]


def _git_checkout() -> bool:
    return (
        shutil.which("git") is not None
        and subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True).returncode == 0
    )


@pytest.mark.skipif(not _git_checkout(), reason="needs git and a git checkout of the project")
def test_time_check_runs_the_baseline_revision_from_its_exported_tree(tmp_path):
    from vggtface.bench.regressions import _run_timer, export_revision, save_problem, time_check

    problem = solve_case(views=8, rows=40, cols=34, noise_px=0.3, seed=1).problem
    root = export_revision("HEAD", tmp_path)
    assert (root / "vggtface" / "__init__.py").is_file() and (root / "plugins" / "solve").is_dir()
    assert export_revision("HEAD", tmp_path) == root  # exported once
    path = save_problem(problem, tmp_path / "p.npz")
    with np.load(path) as z:
        np.testing.assert_array_equal(z["tracks"], problem.tracks)
        assert "candidates" not in z.files  # None fields are left out
    # the exported tree's code is what runs: a solver it breaks fails there, not here
    (root / "vggtface" / "bench" / "synthetic.py").write_text("raise ImportError('the exported tree ran')\n")
    with pytest.raises(RuntimeError, match="the exported tree ran"):
        _run_timer(str(root), path, 1, {})
    shutil.rmtree(root)
    out = time_check(problem, tmp_path, "HEAD", {}, rounds=1, repeat=1)
    assert set(out["seconds"]) == {"default", "baseline"} and out["ratio_cpu"] > 0
    assert len(out["iterations"]["baseline"]) == len(out["iterations"]["default"]) == 1


def test_baseline_overrides_reach_the_solver(tmp_path):
    """--baseline-rev none: this code with --baseline-set; a set that changes the solve shows in
    its iteration count."""
    from vggtface.bench.regressions import _parse_sets, time_check

    problem = solve_case(views=8, rows=40, cols=34, noise_px=0.3, seed=1).problem
    sets = _parse_sets(["ceres-topba.max_iterations=1"])
    assert sets == {"ceres-topba": {"max_iterations": 1}}
    out = time_check(problem, tmp_path, None, sets, rounds=1, repeat=1)
    assert out["iterations"]["baseline"][0] <= 2 < out["iterations"]["default"][0]
    assert any("without converging" in w for w in out["warnings"]["baseline"]) and out["warnings"]["default"] == []


def test_the_checks_leave_the_held_out_family_out_unless_named(tmp_path, monkeypatch, capsys):
    from vggtface.bench import regressions

    seen = []

    def build_family_case(family, name, *args):
        seen.append(family)
        return (None, None, None, None, {})

    def run_solver(label, *args):
        return {"chamfer_mean_mm": 1.0, "per_vertex_mm": 1.0, "warnings": []}

    monkeypatch.setattr(regressions, "build_family_case", build_family_case)
    monkeypatch.setattr(regressions, "build_case", lambda name, *args: build_family_case("classic", name))
    monkeypatch.setattr(regressions, "run_solver", run_solver)
    argv = ["--workdir", str(tmp_path), "--checks", "fusion"]
    assert regressions.main(argv) == 0
    assert "phone" not in seen and {"classic", "selfie", "rig", "drift"} <= set(seen)
    seen.clear()
    assert regressions.main([*argv, "--family", "phone"]) == 0
    assert set(seen) == {"phone"}
    assert "| phone |" in capsys.readouterr().out


@pytest.mark.parametrize("mean_mm, verdict", [(1.04, 0), (1.10, 1)])
def test_the_fusion_check_holds_the_papers_fusion_within_5_percent_of_the_official_start(
    tmp_path, monkeypatch, capsys, mean_mm, verdict
):
    """The check solves each case from fusion=mean and from min-reprojection (the official start)
    and fails when the family's mean ratio passes 1.05."""
    from vggtface.bench import regressions

    def build(family, name, workdir, template, seed, fusion, tracks):
        return (fusion, None, None, None, {})  # the "problem" is the fusion it was built from

    def run_solver(label, problem, *args):
        return {"chamfer_mean_mm": {"mean": mean_mm, "min-reprojection": 1.0}[problem], "warnings": []}

    monkeypatch.setattr(regressions, "build_family_case", build)
    monkeypatch.setattr(regressions, "run_solver", run_solver)
    assert regressions.main(["--workdir", str(tmp_path), "--checks", "fusion", "--family", "selfie"]) == verdict
    out = capsys.readouterr().out
    assert f"| selfie | 4 | {mean_mm:.3f} | {mean_mm:.3f} | {'ok' if verdict == 0 else 'NO'} |" in out


@pytest.mark.parametrize("paper_mm, warnings, verdict", [(1.08, [], 0), (1.12, [], 1), (0.9, ["solve: degenerate"], 1)])
def test_the_paper_check_fails_a_family_with_a_warning_or_a_case_over_1_10x(
    tmp_path, monkeypatch, capsys, paper_mm, warnings, verdict
):
    """topba-paper against alternating on every case of the family: each family's verdict is printed,
    and the run's last line names the checks that failed."""
    from vggtface.bench import regressions

    def build(family, name, workdir, template, seed, fusion, tracks):
        return (None, None, None, None, {})

    def run_solver(label, *args):
        if label == "topba-paper":
            return {"chamfer_mean_mm": paper_mm, "warnings": warnings}
        return {"chamfer_mean_mm": 1.0, "warnings": []}

    monkeypatch.setattr(regressions, "build_family_case", build)
    monkeypatch.setattr(regressions, "run_solver", run_solver)
    out_json = tmp_path / "reg.json"
    argv = ["--workdir", str(tmp_path), "--checks", "paper", "--family", "rig", "--json", str(out_json)]
    assert regressions.main(argv) == verdict
    out = capsys.readouterr().out
    mark = "ok" if verdict == 0 else "NO"
    row = f"| rig | 4 | {paper_mm:.3f} | {paper_mm:.3f} | {4 if warnings else 0} | 0 | {mark} |"
    assert row in out
    last = out.strip().splitlines()[-1]
    assert last == ("all checks passed" if verdict == 0 else "all checks did NOT pass (failed: paper)")
    assert json.loads(out_json.read_text())["failed"] == ([] if verdict == 0 else ["paper"])
