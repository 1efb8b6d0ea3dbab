"""The whole pipeline on synthetic captures, against the ground truth (issue: core toolkit)."""

from __future__ import annotations

import pytest

from vggtface.demo import demo_config, errors_mm, make_synthetic_capture
from vggtface.pipeline import Pipeline


@pytest.fixture(scope="module")
def procedural_capture(tmp_path_factory):
    return make_synthetic_capture(
        tmp_path_factory.mktemp("cap") / "procedural", template="procedural", views=16, seed=0
    )


def _run(capture, ws, template_cfg, level, *sets):
    pipe = Pipeline(ws, demo_config(capture, template_cfg, level, 0, list(sets)))
    pipe.run()
    return pipe.workspace, errors_mm(pipe.workspace, capture)


def test_exact_inputs_recover_the_ground_truth_and_ba_does_not_hurt(procedural_capture, tmp_path):
    # fusion=mean (the paper's, the default): from min-reprojection the start is already better
    # than the 8 px-gated BA can keep at level none (see the README's solver table)
    ws, none = _run(procedural_capture, tmp_path / "ws", {"plugin": "procedural"}, "none", "solve=none", "fusion=mean")
    # measured: none 0.198, ceres-ba 0.129, ceres-topba 0.106 mm per vertex; bounds about 1.5x
    assert none["per_vertex_mean_mm"] < 0.3
    _, ba = _run(procedural_capture, tmp_path / "ws", {"plugin": "procedural"}, "none", "solve=ceres-ba", "fusion=mean")
    assert ba["per_vertex_mean_mm"] < 0.19
    assert ba["per_vertex_mean_mm"] < 0.8 * none["per_vertex_mean_mm"]  # BA improves on its start
    # the geometry half was reused: only solve and mesh ran twice
    assert len(ws.runs("tracks")) == 1 and len(ws.runs("solve")) == 2
    _, topba = _run(procedural_capture, tmp_path / "ws", {"plugin": "procedural"}, "none")  # the defaults
    assert topba["per_vertex_mean_mm"] < 0.16
    mesh = ws.current("mesh")
    assert {"mesh.ply", "mesh.obj", "cameras/cameras.txt", "cameras/images.txt"} <= set(mesh.files())


def test_typical_noise_on_flame_ceres_ba_beats_no_ba(shared, tmp_path):
    ply = shared("data", "flame_face", "flame_face_template.ply")
    sets = [f"template.path={ply}"]
    capture = make_synthetic_capture(tmp_path / "flame", template="flame-face", template_sets=sets, views=16, seed=0)
    template = {"plugin": "flame-face", "path": str(ply)}
    _, none = _run(capture, tmp_path / "ws", template, "typical", "solve=none", "fusion=min-reprojection")
    _, ba = _run(capture, tmp_path / "ws", template, "typical", "solve=ceres-ba", "fusion=min-reprojection")
    # measured: none 1.373, ceres-ba 1.091, ceres-topba 0.832 mm per vertex (min-reprojection)
    assert ba["per_vertex_mean_mm"] < 0.9 * none["per_vertex_mean_mm"] and ba["per_vertex_mean_mm"] < 1.6
    _, topba = _run(capture, tmp_path / "ws", template, "typical")
    assert topba["per_vertex_mean_mm"] < 1.25 and topba["per_vertex_mean_mm"] < 0.85 * ba["per_vertex_mean_mm"]
    _, none_mean = _run(capture, tmp_path / "ws", template, "typical", "solve=none", "fusion=mean")
    _, ba_mean = _run(capture, tmp_path / "ws", template, "typical", "solve=ceres-ba", "fusion=mean")
    assert ba_mean["per_vertex_mean_mm"] < 0.9 * none_mean["per_vertex_mean_mm"]  # 3.17 against 3.83
