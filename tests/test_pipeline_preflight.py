"""The runner's check before the first stage: every plugin that cannot run here is named at once,
one sentence each with its one line of what to do, and nothing runs."""

from __future__ import annotations

import pytest

from tests.cli_support import synth_capture
from vggtface.cli import main


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("synth") / "capture")


def test_every_missing_piece_is_reported_before_any_stage_runs(capsys, capture, tmp_path, monkeypatch):
    monkeypatch.delenv("PIXEL3DMM_UV_CKPT", raising=False)
    monkeypatch.delenv("PIXEL3DMM_CODE_BASE", raising=False)
    ws = tmp_path / "ws"
    capsys.readouterr()
    assert (
        main(
            [
                "run",
                str(capture),
                "-w",
                str(ws),
                "--set",
                "template=procedural",
                "--set",
                f"geometry.weights={tmp_path / 'no.safetensors'}",
                "--set",
                f"uv.checkpoint={tmp_path / 'no.ckpt'}",
                "--set",
                "uv.mask=none",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("Error: 2 problems, found before any stage ran:")
    assert (
        f"Stage 'geometry' cannot run with plugin 'vggt': VGGT weights file {tmp_path / 'no.safetensors'} does not "
        "exist"
        in err
    )
    assert (
        "Stage 'uv' cannot run with plugin 'pixel3dmm': " in err
        and "\n    To fix: `vggtface models download pixel3dmm`" in err
    )
    assert (
        len(err.strip().splitlines()) == 4
    )  # the header, the geometry sentence, the uv sentence and its one line of what to do
    assert not ws.exists() or not (ws / "template").exists()  # nothing ran first
