"""Progress bars (vggtface.progress): none when the stream is not a terminal, bars that advance
by the units of each step on a forced stream (VGGTFACE_PROGRESS=1), none with VGGTFACE_QUIET."""

from __future__ import annotations

import numpy as np
import pytest

from tests.cli_support import synth_capture
from vggtface.cli import main


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("synth") / "capture")


def _run_to_the_solve(capture, ws) -> int:
    """``vggtface run`` with the oracle backbone and UV up to the solve, in this process."""
    oracles = ["--set", "geometry=oracle", "--set", "uv=oracle"]
    return main(["run", str(capture), "-w", str(ws), *oracles, "--until", "solve"])


def test_no_progress_output_when_not_a_tty(capsys, capture, tmp_path, monkeypatch):
    monkeypatch.delenv("VGGTFACE_PROGRESS", raising=False)
    monkeypatch.delenv("VGGTFACE_QUIET", raising=False)
    capsys.readouterr()
    assert _run_to_the_solve(capture, tmp_path / "ws") == 0
    err = capsys.readouterr().err  # pytest's capture is not a TTY
    assert "━" not in err and "\x1b[" not in err and "running ..." not in err, err


def test_progress_bars_advance_on_a_forced_stream(capsys, capture, tmp_path, monkeypatch):
    import io
    import torch

    from vggtface.plugins.pixel3dmm.ensemble import predict_uv
    from vggtface.progress import enabled, progress

    monkeypatch.delenv("VGGTFACE_QUIET", raising=False)
    monkeypatch.setenv("VGGTFACE_PROGRESS", "1")
    stream = io.StringIO()
    assert enabled(stream) and list(
        progress(range(0, 5, 2), "uv: batches", total=5, weight=lambda s: min(5, s + 2) - s, stream=stream)
    ) == [0, 2, 4]
    text = stream.getvalue()
    assert all(f"{k}/5" in text for k in (2, 4, 5)) and "uv: batches" in text  # by the units of each batch
    monkeypatch.setenv("VGGTFACE_QUIET", "1")
    assert not enabled(stream)
    monkeypatch.delenv("VGGTFACE_QUIET")

    capsys.readouterr()
    uv = predict_uv(lambda x: torch.zeros(x.shape[0], 1, 2, 8, 8), np.zeros((5, 8, 8, 3), np.float32), batch_size=2)
    err = capsys.readouterr().err
    assert uv.shape == (5, 8, 8, 2) and "uv: Pixel3DMM (images)" in err and "4/5" in err and "5/5" in err
    assert _run_to_the_solve(capture, tmp_path / "ws") == 0
    err = capsys.readouterr().err
    assert "frames: reading photos" in err and "3/3" in err and "solve: rounds" in err
