"""template=flame-face keeps its built template (subdivision, regions) in the user cache:
a second workspace loads it instead of building it; the key is the files' contents and the
params that shape the result."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from vggtface.pipeline import Pipeline
from vggtface.plugins.template import build as template_build
from vggtface.plugins.template import download
from vggtface.user_cache import user_cache_dir


@pytest.fixture
def flame_dir(shared, tmp_path) -> Path:
    src = shared("data", "flame_face")
    d = tmp_path / "flame"
    d.mkdir()
    for name in ("flame_face_template.ply", "flame_face_template_uvs.npy"):
        shutil.copy(src / name, d / name)
    return d


@pytest.fixture
def builds(monkeypatch) -> list[int]:
    """Counts the calls of build_template (the subdivision and the regions)."""
    calls: list[int] = []
    real = template_build.build_template

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(template_build, "build_template", counting)
    return calls


def _template(ws: Path, ply: Path, **params):
    (outcome,) = Pipeline(ws, {"template": {"plugin": "flame-face", "path": str(ply), **params}}).run(["template"])
    return outcome.artifact


def test_a_second_workspace_reuses_the_built_template(flame_dir, builds, monkeypatch, tmp_path):
    monkeypatch.delenv("VGGTFACE_TEMPLATE", raising=False)
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    ply = flame_dir / "flame_face_template.ply"
    first = _template(tmp_path / "ws1", ply)
    assert len(builds) == 1 and first.attrs["build_cache"] == "built"
    assert len(list((tmp_path / "cache" / "templates").glob("*.npz"))) == 1
    second = _template(tmp_path / "ws2", ply)
    assert len(builds) == 1 and second.attrs["build_cache"] == "reused"
    assert second.fingerprint == first.fingerprint and second.names() == first.names()
    for name in first.names():
        a, b = first[name], second[name]
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert {k: v for k, v in second.attrs.items() if k in ("front", "centre", "up", "extent", "regions")} == {
        k: v for k, v in first.attrs.items() if k in ("front", "centre", "up", "extent", "regions")
    }
    moved = tmp_path / "elsewhere"  # the same files somewhere else: same key, attrs name the new place
    shutil.copytree(flame_dir, moved)
    third = _template(tmp_path / "ws3", moved / "flame_face_template.ply")
    assert len(builds) == 1 and third.attrs["ply"] == str(moved / "flame_face_template.ply")
    _template(tmp_path / "ws4", ply, subdivision=0)  # another shape: built
    assert len(builds) == 2
    _template(tmp_path / "ws5", ply, build_cache=False)  # off: built, nothing read
    assert len(builds) == 3


def test_an_unreadable_cache_entry_is_built_again_and_replaced(flame_dir, builds, monkeypatch, tmp_path):
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    ply = flame_dir / "flame_face_template.ply"
    good = _template(tmp_path / "ws1", ply)
    (entry,) = (tmp_path / "cache" / "templates").glob("*.npz")
    entry.write_bytes(entry.read_bytes()[:1000])  # truncated
    again = _template(tmp_path / "ws2", ply)
    assert len(builds) == 2 and again.attrs["build_cache"] == "built"
    np.testing.assert_array_equal(again["vertices"], good["vertices"])
    _template(tmp_path / "ws3", ply)
    assert len(builds) == 2  # the replaced entry is read


def test_the_cache_root_is_vggtface_cache_else_platformdirs(monkeypatch, tmp_path):
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "mine"))
    assert user_cache_dir() == tmp_path / "mine"
    assert download.default_cache_dir().parent.parent == tmp_path / "mine"  # downloads share the root
    monkeypatch.delenv("VGGTFACE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))  # what platformdirs reads on Linux
    import sys

    if sys.platform.startswith("linux"):
        assert user_cache_dir() == tmp_path / "xdg" / "vggtface"
    import platformdirs

    assert user_cache_dir() == Path(platformdirs.user_cache_dir("vggtface", appauthor=False))


def test_the_key_holds_the_build_code(flame_dir, builds, monkeypatch, tmp_path):
    from vggtface.plugins.template import flame_face

    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    ply = flame_dir / "flame_face_template.ply"
    _template(tmp_path / "ws1", ply)
    monkeypatch.setattr(flame_face, "_build_code_identity", lambda: "sha256:edited")  # build.py etc. changed
    again = _template(tmp_path / "ws2", ply)
    assert len(builds) == 2 and again.attrs["build_cache"] == "built"


def test_file_hashes_are_remembered_across_processes_in_the_user_cache(tmp_path, monkeypatch):
    import os
    import time

    from vggtface import identity

    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    for name, value in (("_SHA_CACHE", {}), ("_PERSISTED", None), ("_UNSAVED", {})):
        monkeypatch.setattr(identity, name, value)
    old, fresh = tmp_path / "old.bin", tmp_path / "fresh.bin"
    old.write_bytes(b"settled photo")
    fresh.write_bytes(b"just written")
    past = time.time() - 60
    os.utime(old, (past, past))
    real_time = time.time
    monkeypatch.setattr(identity.time, "time", lambda: real_time() + 60)  # old's status change (ctime) settled too
    identity.files_identity([old])
    monkeypatch.setattr(identity.time, "time", real_time)
    expected = identity.files_identity([old, fresh])
    memo = json.loads((tmp_path / "cache" / identity.MEMO_FILE).read_text())
    assert len(memo) == 1 and next(iter(memo)).startswith(str(old.resolve()))  # a fresh file is not remembered
    # a new process: nothing in memory; the settled file's hash comes from the memo, unread
    monkeypatch.setattr(identity, "_SHA_CACHE", {})
    monkeypatch.setattr(identity, "_PERSISTED", None)
    real_open = open
    def guarded_open(p, *a, **k):
        if str(p) == str(old):
            pytest.fail(f"{p} was read")
        return real_open(p, *a, **k)

    monkeypatch.setattr("builtins.open", guarded_open)
    assert identity.files_identity([old, fresh]) == expected
    monkeypatch.setattr("builtins.open", real_open)
    old.write_bytes(b"settled photx")  # same size, new mtime: hashed again
    assert identity.files_identity([old, fresh]) != expected
