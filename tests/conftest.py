"""Shared fixtures: the development data in ../shared (through VGGTFACE_SHARED), temp workspaces."""

from __future__ import annotations

import os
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
