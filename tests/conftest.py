"""Shared fixtures: the development data in ../shared (through VGGTFACE_SHARED), temp workspaces."""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]

# No test downloads model files from the internet: runs of the default plugins stop with the
# offline sentence instead of fetching gigabytes (CI may have a network). Tests of the download
# code unset it and serve the files from a local server.
os.environ.setdefault("VGGTFACE_OFFLINE", "1")


def shared_root() -> Path:
    return Path(os.environ.get("VGGTFACE_SHARED", PROJECT_ROOT.parent / "shared")).resolve()


def shared_path(*parts: str) -> Path:
    """A path inside the shared development data; skips the test (with the reason) when absent."""
    path = shared_root().joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared development data not found: {path} (set VGGTFACE_SHARED)")
    return path


@pytest.fixture
def shared():
    return shared_path


def _purge(prefix: str) -> None:
    for name in [m for m in sys.modules if m == prefix or m.startswith(prefix + ".")]:
        del sys.modules[name]


@pytest.fixture
def facer_double(monkeypatch, tmp_path):
    """The pyfacer TEST DOUBLE (tests/doubles/facer_package_double) importable as ``facer``, ahead
    of a real pyfacer, and two weight-file stand-ins: yields (facer module, detector path, parser path)."""
    monkeypatch.syspath_prepend(str(PROJECT_ROOT / "tests" / "doubles" / "facer_package_double"))
    _purge("facer")
    facer = importlib.import_module("facer")
    facer.ParserDouble.scales.clear()
    det, par = tmp_path / "det.pth", tmp_path / "par.pt"
    det.write_bytes(b"detector weights stand-in")
    par.write_bytes(b"parser weights stand-in")
    yield facer, str(det), str(par)
    _purge("facer")
