"""The verbs synth, demo, inspect and eval through the CLI entry point, on one small capture:
what they write to disk, what they print, their exit codes; verify and config of a missing
workspace; what `vggtface plugins` lists."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from tests.cli_support import clean, cli_process
from vggtface.artifacts import Workspace
from vggtface.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A 4-view demo on a coarse procedural template (about 3 s), with its printed output."""
    root = tmp_path_factory.mktemp("demo")
    capture = pytest.MonkeyPatch()
    import io
    import sys

    buf = io.StringIO()
    capture.setattr(sys, "stdout", buf)
    try:
        code = main(["demo", str(root), "--views", "4", "--set", "template.spacing=0.01"])
    finally:
        capture.undo()
    assert code == 0, buf.getvalue()
    return root, buf.getvalue()


def test_synth_writes_the_views_and_the_ground_truth(tmp_path):
    import cv2

    assert main(["synth", str(tmp_path / "a"), "--views", "3", "--size", "64", "--seed", "5"]) == 0
    assert main(["synth", str(tmp_path / "b"), "--views", "3", "--size", "64", "--seed", "6"]) == 0
    a = tmp_path / "a"
    assert sorted(p.name for p in a.glob("view_*.png")) == ["view_00.png", "view_01.png", "view_02.png"]
    assert cv2.imread(str(a / "view_01.png")).shape == (64, 64, 3)
    assert (a / "ground_truth.ply").stat().st_size > 0
    with np.load(a / "synthetic.npz") as npz, np.load(tmp_path / "b" / "synthetic.npz") as other:
        assert npz["depth"].shape == (3, 64, 64) and npz["extrinsic"].shape == (3, 3, 4)
        assert npz["mask"].any(axis=(1, 2)).all()  # the face is in every view
        assert not np.allclose(npz["extrinsic"], other["extrinsic"])  # the seed moves the cameras


def test_synth_with_an_unknown_template_is_a_user_error(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "a"), "--template", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("Error: ") and "nope" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "a" / "synthetic.npz").exists()


def test_demo_runs_every_stage_and_prints_small_errors(demo):
    root, out = demo
    ws = Workspace(root / "workspace")
    for stage in ("template", "frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh"):
        assert ws.current(stage) is not None, stage
    assert ws.current("geometry").attrs["plugin"] == "oracle" and ws.current("frames").shape("images")[0] == 4
    printed = dict(re.findall(r"^\s+(per_vertex_mean_mm|chamfer_mean_mm)\s+([0-9.]+)$", out, re.M))
    assert 0.0 < float(printed["per_vertex_mean_mm"]) < 2.0  # mm, typical noise, 4 views
    assert 0.0 < float(printed["chamfer_mean_mm"]) < 1.0
    mesh = ws.current("mesh")
    assert f"output: {mesh.file_path('mesh.ply')}" in out
    assert len(mesh["vertices"]) == len(mesh["kept"]) > 100


def test_inspect_prints_one_stage_and_exports_its_views(demo, tmp_path, capsys):
    root, _ = demo
    ws = root / "workspace"
    solve = Workspace(ws).current("solve")
    capsys.readouterr()
    assert main(["inspect", str(ws), "solve", "--export", str(tmp_path / "views")]) == 0
    out = capsys.readouterr().out
    n, v = len(solve["points"]), len(solve["extrinsic"])
    assert f"fingerprint  {solve.fingerprint}" in out
    assert re.search(rf"points\s+float32\s+\[{n},3\]", out)
    assert f"true {int(solve['inliers'].sum())}/{n * v} " in out
    assert "tracks" not in out.split("solve", 1)[0]  # only the stage asked for
    wrote = int(re.search(r"wrote (\d+) files to", out).group(1))
    files = [p for p in (tmp_path / "views").rglob("*") if p.is_file()]
    assert wrote == len(files) > 0
    assert any(p.suffix == ".ply" for p in files)


def test_inspect_errors_are_one_sentence(demo, tmp_path, capsys):
    root, _ = demo
    assert main(["inspect", str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["inspect", str(root / "workspace"), "nosuchstage"]) == 2
    assert "Unknown stage 'nosuchstage'" in capsys.readouterr().err


def test_eval_of_a_similarity_moved_copy_is_zero_and_of_the_demo_small(demo, tmp_path, capsys):
    from vggtface.evaluation import load_mesh

    root, _ = demo
    gt = root / "capture" / "ground_truth.ply"
    g = load_mesh(gt)
    angle = 0.3
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moved = 2.5 * g["vertices"] @ rot.T + np.array([0.1, -0.2, 0.3])
    obj = tmp_path / "moved.obj"
    obj.write_text(
        "".join(f"v {x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in moved)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in g["faces"])
    )
    capsys.readouterr()
    assert main(["eval", str(obj), "--gt", str(gt), "--json", str(tmp_path / "m.json")]) == 0
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics["per_vertex_mean_mm"] < 1e-3 and metrics["scale"] == pytest.approx(1 / 2.5, rel=1e-6)
    assert f"{metrics['per_vertex_mean_mm']:.4f}" in capsys.readouterr().out

    mesh = Workspace(root / "workspace").current("mesh")
    assert main(["eval", mesh.file_path("mesh.ply"), "--gt", str(gt), "--json", str(tmp_path / "d.json")]) == 0
    demo_metrics = json.loads((tmp_path / "d.json").read_text())
    assert 0.01 < demo_metrics["per_vertex_mean_mm"] < 2.0


def test_eval_of_a_missing_file_names_it(tmp_path, capsys):
    assert main(["eval", str(tmp_path / "a.ply"), "--gt", str(tmp_path / "b.ply")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"Error: MESH file {tmp_path / 'a.ply'} does not exist."


def test_verify_and_config_of_a_missing_workspace(capsys, tmp_path):
    clean(capsys, ["verify", str(tmp_path / "none")], "does not exist")
    clean(capsys, ["config", str(tmp_path / "none")], "does not exist")


def test_plugins_says_weights_will_be_downloaded_and_lists_allowed_values_and_defaults(tmp_path):
    import socket

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    try:
        port = server.getsockname()[1]
        proc, _ = cli_process(
            ["plugins", "geometry"], HF_HOME=str(tmp_path / "hf"), HF_ENDPOINT=f"http://127.0.0.1:{port}"
        )
    finally:
        server.close()
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    block = out[out.index("  vggt (default)") : out.index("  vggt-pointmap")]
    assert (
        f"status: weights not cached; will download about 5 GB from http://127.0.0.1:{port}/facebook/VGGT-1B" in block
    )
    assert "dtype (one of auto|float32|bfloat16|float16) = 'auto'" in block
    assert "level (one of none|low|typical|hard|stress)" in out and "  oracle (default)" not in out
    assert sum(line.strip().startswith(tuple(f"{n} (default)" for n in ("vggt",))) for line in out.splitlines()) == 1
