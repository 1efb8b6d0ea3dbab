"""uv=pixel3dmm when the packages it needs are missing (timm, pyfacer): one sentence and one line of what to
do, through the CLI."""

from __future__ import annotations

import pytest

from tests.cli_support import clean, synth_capture


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("synth") / "capture")


def test_timm_and_facer_missing_is_one_sentence_and_one_line(capsys, capture, tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n in ("timm", "facer") else real(n, *a))
    (tmp_path / "uv.ckpt").write_bytes(b"a checkpoint stand-in")  # the weights are there; the packages are not
    err = clean(
        capsys,
        [
            "run",
            str(capture),
            "-w",
            str(tmp_path / "ws"),
            "--set",
            "template=procedural",
            "--set",
            "geometry=oracle",
            "--set",
            f"uv.checkpoint={tmp_path / 'uv.ckpt'}",
        ],
        "uv=pixel3dmm needs the timm package",
    )
    first, fix = err.splitlines()
    assert "pyfacer" not in err and first.count(". ") == 0 and first.endswith(".")  # without pyfacer: the fallback mask
    assert fix.startswith("To fix: `pip install 'vggtface[models]'`") and len(err) < 450, len(err)
