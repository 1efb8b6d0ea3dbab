"""`vggtface synth` (vggtface.demo): sizes checked before anything is written, the capture's
template recorded (configuration and identity) so `vggtface run` on the capture uses it."""

from __future__ import annotations

import json

import pytest

from tests.cli_support import clean, installed_all, one_sentence, synth_capture
from vggtface.artifacts import Workspace
from vggtface.cli import main


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("synth") / "capture")


@pytest.mark.parametrize(
    "args, match", [(["--views", "0"], "--views 0"), (["--views", "1"], "--views 1"), (["--size", "0"], "--size 0")]
)
def test_synth_bad_sizes(capsys, tmp_path, args, match):
    clean(capsys, ["synth", str(tmp_path / "cap"), *args], match)
    assert not (tmp_path / "cap").exists()


def test_synth_records_its_template_and_the_readme_line_runs_on_it(capsys, capture, tmp_path):
    from vggtface.plugins.template.procedural import ProceduralTemplate
    from vggtface.synth import load_capture

    record = json.loads((capture / "capture.json").read_text())["template"]
    assert record["config"]["plugin"] == "procedural"
    assert record["identity"] == {
        "plugin": "procedural",
        "version": ProceduralTemplate.version,
        "settings": {},
        "resources": {},
    }
    assert load_capture(capture, images=False).template == record  # also in synthetic.npz's meta
    ws = tmp_path / "ws"
    # the README line as written (until tracks, the first stage that joins template and oracle maps)
    assert (
        main(
            ["run", str(capture), "-w", str(ws), "--set", "geometry=oracle", "--set", "uv=oracle", "--until", "tracks"]
        )
        == 0
    )
    w = Workspace(ws)
    assert w.current("template").attrs["plugin"] == "procedural"
    assert w.current("template").attrs["params"] == {k: v for k, v in record["config"].items() if k != "plugin"}
    assert w.current("tracks") is not None


def test_synth_and_demo_refuse_bad_requests_through_the_installed_cli(tmp_path):
    """Refused before anything is rendered: too few views (demo as synth), an output that is a
    file or lies under one, a bad --level or --set."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases = [
        (["demo", tmp_path / "d0", "--views", "0"], ("--views 0", "at least 2 views")),
        (["demo", tmp_path / "d1", "--views", "1"], ("--views 1",)),
        (["synth", afile], (f"The output {afile} is a file",)),
        (["synth", afile / "x", "--views", "2", "--size", "32"], (f"lies under the file {afile}",)),
        (["demo", afile], (f"The output {afile} is a file",)),
        (["demo", tmp_path / "d2", "--views", "3", "--level", "frob"], ("geometry.level",)),
        (["demo", tmp_path / "d3", "--views", "3", "--set", "solve.lam=-1"], ("solve.lam",)),
    ]
    for (args, words), proc in zip(cases, installed_all([a for a, _ in cases])):
        one_sentence(proc, *words)
    assert not any((tmp_path / d).exists() for d in ("d0", "d1", "d2", "d3"))


def test_demo_reuses_its_capture_only_when_it_is_the_one_asked_for(tmp_path):
    from vggtface.demo import check_existing_capture, make_synthetic_capture

    out = tmp_path / "demo"
    make_synthetic_capture(out / "capture", views=2, size=48)
    check_existing_capture(out / "capture", 2, 0, "procedural")  # the same request: reused
    cases = [(["--views", "3"], "--views 2 (asked: 3)"), (["--views", "2", "--seed", "4"], "--seed 0 (asked: 4)"),
             (["--views", "2", "--template", "flame-face"], "--template procedural (asked: flame-face)")]
    for (args, words), proc in zip(cases, installed_all([["demo", out, *a] for a, _ in cases])):
        one_sentence(proc, words, f"delete {out / 'capture'}")
    assert not (out / "workspace").exists()


def test_synth_over_a_larger_capture_leaves_only_its_own_views(capsys, tmp_path):
    out = tmp_path / "cap"
    assert main(["synth", str(out), "--views", "4", "--size", "48"]) == 0
    assert main(["synth", str(out), "--views", "2", "--size", "48"]) == 0
    assert sorted(p.name for p in out.glob("view_*.png")) == ["view_00.png", "view_01.png"]
