"""What makes a cached stage run again: external files rewritten in place, a plugin version
bump, and ``--force`` (which re-runs the stage and everything downstream, nothing upstream)."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface.artifacts import Workspace
from vggtface.config import merge
from vggtface.pipeline import Pipeline

from tests import toy_plugins as toy

STAGES = ["template", "frames", "geometry"]


@pytest.fixture(autouse=True)
def _toys():
    toy.register_all()
    toy.CALLS.clear()
    yield


def _run(ws, cfg, force=frozenset()):
    return {o.stage: o for o in Pipeline(ws, cfg).run(STAGES, force=set(force))}


def _photo(path, value: int) -> None:
    import cv2

    assert cv2.imwrite(str(path), np.full((24, 24, 3), value, np.uint8))


def test_photo_rewritten_in_place_reruns_frames_and_downstream(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(2):
        _photo(photos / f"view_{i}.png", 40)
    cfg = merge(toy.TOY_CONFIG, {"frames": {"plugin": "images", "input": str(photos)}})
    first = _run(tmp_path / "ws", cfg)
    np.testing.assert_allclose(Workspace(tmp_path / "ws").current("geometry")["depth"], 40.0)
    toy.CALLS.clear()
    assert all(o.status == "cached" for o in _run(tmp_path / "ws", cfg).values())

    _photo(photos / "view_1.png", 100)  # same name, same size, new pixels
    toy.CALLS.clear()
    second = _run(tmp_path / "ws", cfg)
    assert {s: o.status for s, o in second.items()} == {"template": "cached", "frames": "ran", "geometry": "ran"}
    assert toy.CALLS == {"geometry": 1}  # frames=images is no toy: only geometry is counted
    assert second["frames"].fingerprint != first["frames"].fingerprint
    assert second["geometry"].fingerprint != first["geometry"].fingerprint
    np.testing.assert_allclose(Workspace(tmp_path / "ws").current("geometry")["depth"], 70.0)


def _npz(path, depth: float) -> None:
    k = np.tile(np.array([[4, 0, 2], [0, 4, 2], [0, 0, 1]], np.float32), (2, 1, 1))
    ext = np.tile(np.eye(3, 4, dtype=np.float32), (2, 1, 1))
    ext[1, 0, 3] = 0.1  # the second view stands beside the first (a baseline)
    np.savez(path, depth=np.full((2, 4, 4), depth, np.float32), extrinsic=ext, intrinsic=k)


def test_npz_rewritten_in_place_reruns_geometry_only(tmp_path):
    path = tmp_path / "geometry.npz"
    _npz(path, 2.0)
    cfg = merge(toy.TOY_CONFIG, {"geometry": {"plugin": "npz", "path": str(path)}})
    first = _run(tmp_path / "ws", cfg)
    np.testing.assert_allclose(Workspace(tmp_path / "ws").current("geometry")["depth"], 2.0)
    _npz(path, 3.0)
    toy.CALLS.clear()
    second = _run(tmp_path / "ws", cfg)
    assert toy.CALLS == {} and second["geometry"].status == "ran"
    assert second["geometry"].fingerprint != first["geometry"].fingerprint
    np.testing.assert_allclose(Workspace(tmp_path / "ws").current("geometry")["depth"], 3.0)


def test_plugin_version_bump_reruns_that_stage_and_downstream(tmp_path, monkeypatch):
    first = _run(tmp_path / "ws", toy.TOY_CONFIG)
    monkeypatch.setattr(toy.ToyFrames, "version", "99")
    toy.CALLS.clear()
    bumped = _run(tmp_path / "ws", toy.TOY_CONFIG)
    assert toy.CALLS == {"frames": 1, "geometry": 1}
    assert bumped["template"].fingerprint == first["template"].fingerprint
    assert bumped["frames"].fingerprint != first["frames"].fingerprint
    assert Workspace(tmp_path / "ws").current("frames").attrs["plugin_version"] == "99"


def test_force_reruns_the_stage_and_downstream_not_upstream(tmp_path):
    first = _run(tmp_path / "ws", toy.TOY_CONFIG)
    toy.CALLS.clear()
    forced = _run(tmp_path / "ws", toy.TOY_CONFIG, force={"frames"})
    assert toy.CALLS == {"frames": 1, "geometry": 1}
    assert {s: o.status for s, o in forced.items()} == {"template": "cached", "frames": "ran", "geometry": "ran"}
    assert {s: o.fingerprint for s, o in forced.items()} == {s: o.fingerprint for s, o in first.items()}
    toy.CALLS.clear()
    _run(tmp_path / "ws", toy.TOY_CONFIG, force={"geometry"})
    assert toy.CALLS == {"geometry": 1}
    ws = Workspace(tmp_path / "ws")
    assert ws.runs("geometry") == [first["geometry"].fingerprint]  # replaced in place, one store
    np.testing.assert_allclose(ws.current("geometry")["depth"], 7.0)


def test_stage_run_force_reruns_only_that_stage(tmp_path):
    _run(tmp_path / "ws", toy.TOY_CONFIG)
    toy.CALLS.clear()
    pipe = Pipeline.from_workspace(Workspace(tmp_path / "ws"))
    assert pipe.run_stage("geometry").status == "cached" and toy.CALLS == {}
    assert pipe.run_stage("geometry", force=True).status == "ran" and toy.CALLS == {"geometry": 1}
