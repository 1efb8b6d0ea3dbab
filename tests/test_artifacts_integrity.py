"""Integrity of the stores: damage is detected (chunk inventory, per-array crc32c), never
trusted and recomputed with a warning; `vggtface verify`; an atomic replacement in commit();
fingerprints keyed by the content of external files, not their paths."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from vggtface.artifacts import ArtifactDamaged, Workspace
from vggtface.cli import main
from vggtface.config import merge
from vggtface.pipeline import Pipeline, fingerprint

from tests import toy_plugins as toy
from tests.helpers import PROJECT_ROOT

STAGES = ["template", "frames", "geometry"]
TOYS = [
    "--set",
    "template=toy",
    "--set",
    "frames=toy",
    "--set",
    "geometry=toy",
    "--set",
    "frames.views=3",
    "--until",
    "geometry",
]


@pytest.fixture(autouse=True)
def _toys():
    toy.register_all()
    toy.CALLS.clear()
    yield


def _chunk_files(store):
    return sorted(p for p in store.rglob("*") if p.is_file() and "c" in p.relative_to(store).parts)


def _run(capsys, tmp_path, *extra):
    capsys.readouterr()
    code = main(["run", str(tmp_path), "-w", str(tmp_path / "ws"), *TOYS, *extra])
    return code, capsys.readouterr()


def test_deleted_chunk_is_detected_and_recomputed_with_a_warning(capsys, tmp_path):
    assert _run(capsys, tmp_path)[0] == 0
    ws = Workspace(tmp_path / "ws")
    good = ws.current("geometry")["depth"].copy()
    store = tmp_path / "ws" / "geometry" / f"{ws.current('geometry').fingerprint}.zarr"
    victim = next(p for p in _chunk_files(store) if "depth" in p.parts)
    victim.unlink()  # zarr alone would read the missing chunk as zeros
    with pytest.raises(ArtifactDamaged, match="depth"):
        ws.current("geometry")["depth"]
    toy.CALLS.clear()
    code, out = _run(capsys, tmp_path)
    assert code == 0, out.err
    assert "Warning:" in out.err and "damaged" in out.err and "geometry" in out.err
    assert toy.CALLS == {"geometry": 1}  # only the damaged stage ran again
    np.testing.assert_array_equal(ws.current("geometry")["depth"], good)
    assert ws.current("geometry").verify() == []


def test_corrupted_upstream_read_by_a_running_stage_is_rebuilt_first(capsys, tmp_path):
    assert _run(capsys, tmp_path)[0] == 0
    ws = Workspace(tmp_path / "ws")
    good = ws.current("geometry")["depth"].copy()
    store = tmp_path / "ws" / "frames" / f"{ws.current('frames').fingerprint}.zarr"
    victim = next(p for p in _chunk_files(store) if "images" in p.parts)
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size: the inventory check cannot see it, the checksum does
    victim.write_bytes(bytes(data))
    toy.CALLS.clear()
    code, out = _run(capsys, tmp_path, "--force", "geometry")
    assert code == 0, out.err
    assert "damaged" in out.err and "frames" in out.err
    assert toy.CALLS.get("frames") == 1 and toy.CALLS.get("geometry", 0) >= 1
    np.testing.assert_array_equal(ws.current("geometry")["depth"], good)


def test_verify_reports_damage_with_a_non_zero_exit(capsys, tmp_path):
    assert _run(capsys, tmp_path)[0] == 0
    capsys.readouterr()
    assert main(["verify", str(tmp_path / "ws")]) == 0
    assert "3 stores ok" in capsys.readouterr().out
    ws = Workspace(tmp_path / "ws")
    store = tmp_path / "ws" / "frames" / f"{ws.current('frames').fingerprint}.zarr"
    _chunk_files(store)[0].unlink()
    assert main(["verify", str(tmp_path / "ws")]) == 2
    captured = capsys.readouterr()
    assert "damaged" in captured.out and "1 of 3 stores are damaged (frames/" in captured.err
    assert len(captured.err.strip().splitlines()) == 1


_KILL_IN_COMMIT = """
import os, signal, sys
from tests import toy_plugins as toy
from vggtface.config import merge
from vggtface.pipeline import Pipeline

real = os.rename
def rename(src, dst):
    if os.path.basename(str(src)).startswith(".tmp-") and not os.path.basename(str(src)).startswith(".tmp-old-"):
        os.kill(os.getpid(), signal.SIGKILL)  # the old store is aside, the new one not yet in place
    return real(src, dst)
toy.register_all()
os.rename = rename
pipe = Pipeline(sys.argv[1], merge(toy.TOY_CONFIG, {"geometry": {"depth": 3.0}}))
pipe.run(["template", "frames", "geometry"], force={"geometry"})
"""


def test_sigkill_between_the_two_renames_of_a_replacement(tmp_path):
    cfg = merge(toy.TOY_CONFIG, {"geometry": {"depth": 3.0}})
    ws_path = tmp_path / "ws"
    first = {o.stage: o for o in Pipeline(ws_path, cfg).run(STAGES)}
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    dead = subprocess.run(
        [sys.executable, "-c", _KILL_IN_COMMIT, str(ws_path)], env=env, capture_output=True, text=True, timeout=120
    )
    assert dead.returncode == -signal.SIGKILL, dead.stderr
    gdir = ws_path / "geometry"
    fp = first["geometry"].fingerprint
    assert not (gdir / f"{fp}.zarr").exists() and any(p.name.startswith(".tmp-old-") for p in gdir.iterdir())
    ws = Workspace(ws_path)
    assert ws.current("geometry") is None  # nothing half-replaced is trusted
    toy.CALLS.clear()
    again = {o.stage: o for o in Pipeline(ws_path, cfg).run(STAGES)}
    assert again["geometry"].status == "cached" and toy.CALLS == {}  # the old complete store came back
    np.testing.assert_array_equal(ws.current("geometry")["depth"], 21.0)
    assert {p.name for p in gdir.iterdir()} == {f"{fp}.zarr", "current.json"}


def _photo(path, value):
    import cv2

    assert cv2.imwrite(str(path), np.full((24, 24, 3), value, np.uint8))


def test_moving_the_capture_folder_recomputes_nothing(tmp_path):
    photos = tmp_path / "a" / "photos"
    photos.mkdir(parents=True)
    for i in range(2):
        _photo(photos / f"view_{i}.png", 40 + i)
    ws = tmp_path / "ws"
    first = {
        o.stage: o
        for o in Pipeline(ws, merge(toy.TOY_CONFIG, {"frames": {"plugin": "images", "input": str(photos)}})).run(STAGES)
    }
    moved = tmp_path / "b" / "elsewhere"
    moved.parent.mkdir()
    shutil.move(str(photos), moved)
    toy.CALLS.clear()
    second = {
        o.stage: o
        for o in Pipeline(ws, merge(toy.TOY_CONFIG, {"frames": {"plugin": "images", "input": str(moved)}})).run(STAGES)
    }
    assert {s: o.status for s, o in second.items()} == {s: "cached" for s in STAGES}
    assert second["frames"].fingerprint == first["frames"].fingerprint and toy.CALLS == {}
    # the cached artifact is read with the new location
    assert second["frames"].artifact.attrs["params"]["input"] == str(moved)


def test_template_path_and_env_var_naming_the_same_files_share_a_fingerprint(shared, tmp_path, monkeypatch):
    src = shared("data", "flame_face")
    copy = tmp_path / "copy"
    shutil.copytree(src, copy)

    def fp(cfg):
        rs = Pipeline(tmp_path / "ws", cfg).resolve("template")
        return fingerprint("template", rs, {}, rs.plugin.resources(rs.params))

    monkeypatch.delenv("VGGTFACE_TEMPLATE", raising=False)
    by_param = fp({"template": {"plugin": "flame-face", "path": str(src / "flame_face_template.ply")}})
    by_dir = fp({"template": {"plugin": "flame-face", "path": str(copy)}})
    monkeypatch.setenv("VGGTFACE_TEMPLATE", str(src))
    by_env = fp({"template": {"plugin": "flame-face"}})
    assert by_param == by_env == by_dir
    monkeypatch.delenv("VGGTFACE_TEMPLATE")
    assert (
        fp({"template": {"plugin": "flame-face", "path": str(copy), "subdivision": 0}}) != by_dir
    )  # a real param still counts
