"""`vggtface synth` (vggtface.demo): sizes checked before anything is written, the capture's
template recorded (configuration and identity) so `vggtface run` on the capture uses it."""

from __future__ import annotations

import json

import pytest

from tests.cli_support import clean, synth_capture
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
