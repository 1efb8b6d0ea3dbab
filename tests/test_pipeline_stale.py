"""A workspace never shows a stale result: stale stages are marked, `stage run` never mixes two
configurations, `run` starts from the workspace's configuration and prints only its own outputs."""

from __future__ import annotations

import json
import shutil
import tomllib

import numpy as np
import pytest

from vggtface.artifacts import Workspace
from vggtface.cli import main

from tests import toy_plugins as toy

SYNTH = ["--set", "template=procedural", "--set", "geometry=oracle", "--set", "uv=oracle", "--set", "solve=none"]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A 4-view synthetic capture and a complete workspace of it (built once, copied per test)."""
    root = tmp_path_factory.mktemp("stale")
    assert main(["synth", str(root / "cap"), "--views", "4", "--size", "128"]) == 0
    assert main(["run", str(root / "cap"), "-w", str(root / "ws"), *SYNTH]) == 0
    return root


@pytest.fixture
def ws(base, tmp_path):
    shutil.copytree(base / "ws", tmp_path / "ws")
    return tmp_path / "ws"


def table(capsys, ws) -> dict[str, str]:
    capsys.readouterr()
    assert main(["stage", "list", "-w", str(ws)]) == 0
    lines = capsys.readouterr().out.splitlines()
    return {line.split()[0]: line for line in lines[1:] if line.split() and not line.startswith("stale")}


def test_stage_list_marks_stale_stages_and_the_input_that_changed(capsys, ws):
    assert main(["stage", "run", "tracks", "-w", str(ws), "--set", "k=8"]) == 0
    rows = table(capsys, ws)
    assert rows["tracks"].split()[1] == "complete"
    assert rows["fusion"].split()[1] == "stale" and "(tracks changed)" in rows["fusion"]
    assert (
        rows["solve"].split()[1] == "stale" and "tracks changed" in rows["solve"] and "fusion is stale" in rows["solve"]
    )
    assert rows["mesh"].split()[1] == "stale" and "solve is stale" in rows["mesh"]
    assert rows["geometry"].split()[1] == "complete"


def test_stage_run_rebuilds_the_stale_stages_between(capsys, ws):
    assert main(["stage", "run", "tracks", "-w", str(ws), "--set", "k=8"]) == 0
    w = Workspace(ws)
    tracks = w.current("tracks")
    assert tracks.attrs["params"]["k"] == 8
    assert main(["stage", "run", "solve", "-w", str(ws)]) == 0
    fusion, solve = w.current("fusion"), w.current("solve")
    assert fusion.attrs["inputs"]["tracks"] == tracks.fingerprint  # rebuilt from the k=8 tracks
    assert (
        solve.attrs["inputs"]["tracks"] == tracks.fingerprint and solve.attrs["inputs"]["fusion"] == fusion.fingerprint
    )
    rows = table(capsys, ws)
    assert [rows[s].split()[1] for s in ("tracks", "fusion", "solve", "mesh")] == [
        "complete",
        "complete",
        "complete",
        "stale",
    ]


def test_run_until_prints_only_outputs_of_its_own_stages(capsys, base, ws):
    capsys.readouterr()
    assert main(["run", str(base / "cap"), "-w", str(ws), "--until", "tracks", "--set", "tracks.k=8"]) == 0
    outputs = [line for line in capsys.readouterr().out.splitlines() if "output:" in line]
    assert outputs and all("/tracks/" in line for line in outputs), outputs
    assert not any("mesh" in line for line in outputs)


def test_run_starts_from_the_workspace_configuration(capsys, base, ws):
    """No --set repeated: the oracle plugins and the k=8 of `stage run` are kept (nothing recomputed)."""
    assert main(["stage", "run", "tracks", "-w", str(ws), "--set", "k=8"]) == 0
    k8 = Workspace(ws).current("tracks").fingerprint
    capsys.readouterr()
    assert main(["run", str(base / "cap"), "-w", str(ws)]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ") and "output" not in line}
    for stage in ("template", "frames", "geometry", "uv", "tracks"):
        assert "cached" in rows[stage], out
    assert Workspace(ws).current("tracks").fingerprint == k8
    assert json.loads((ws / "config.json").read_text())["geometry"]["plugin"] == "oracle"


def test_fresh_starts_from_the_defaults(tmp_path):
    toy.register_all()
    ws = tmp_path / "ws"
    toys = ["--set", "template=toy", "--set", "frames=toy", "--set", "geometry=toy", "--until", "geometry"]
    assert main(["run", str(tmp_path), "-w", str(ws), *toys, "--set", "geometry.depth=2"]) == 0
    assert main(["run", str(tmp_path), "-w", str(ws), "--until", "geometry"]) == 0  # keeps depth=2
    np.testing.assert_allclose(Workspace(ws).current("geometry")["depth"], 14.0)
    assert main(["run", str(tmp_path), "-w", str(ws), "--fresh", *toys]) == 0  # depth back to its default 1
    np.testing.assert_allclose(Workspace(ws).current("geometry")["depth"], 7.0)


def test_a_failed_run_does_not_overwrite_config_json(capsys, tmp_path):
    toy.register_all()
    ws = tmp_path / "ws"
    toys = ["--set", "template=toy", "--set", "frames=toy", "--set", "geometry=toy", "--until", "geometry"]
    assert main(["run", str(tmp_path), "-w", str(ws), *toys]) == 0
    before = (ws / "config.json").read_text()
    assert main(["run", str(tmp_path), "-w", str(ws), *toys, "--set", "geometry.bad_views=true"]) == 2
    assert (ws / "config.json").read_text() == before
    assert main(["stage", "run", "geometry", "-w", str(ws), "--set", "bad_views=true"]) == 2
    assert (ws / "config.json").read_text() == before


def test_config_prints_toml_that_config_accepts(capsys, base, ws, tmp_path):
    capsys.readouterr()
    assert main(["config", str(ws)]) == 0
    text = capsys.readouterr().out
    cfg = tomllib.loads(text)
    assert cfg["geometry"]["plugin"] == "oracle" and cfg["tracks"]["k"] == 5 and cfg["solve"]["plugin"] == "none"
    (tmp_path / "cfg.toml").write_text(text)
    fresh = tmp_path / "again"
    shutil.copytree(ws, fresh)
    capsys.readouterr()
    assert main(["run", str(base / "cap"), "-w", str(fresh), "--fresh", "--config", str(tmp_path / "cfg.toml")]) == 0
    out = capsys.readouterr().out
    assert out.count("cached") == 9, out  # the same configuration: every stage re-used


def test_stage_run_accepts_stage_equals_plugin(capsys, ws):
    assert main(["stage", "run", "solve", "-w", str(ws), "--set", "solve=joint-lm"]) == 0
    assert Workspace(ws).current("solve").attrs["plugin"] == "joint-lm"
    assert json.loads((ws / "config.json").read_text())["solve"]["plugin"] == "joint-lm"
