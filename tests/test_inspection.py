"""vggtface inspect: summaries of a small hand-made workspace with known values (its exports: test_export.py)."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface import inspection as insp
from vggtface.artifacts import Workspace
from vggtface.errors import UserError
from vggtface.plugin import Result

V, S, H, W, HU, N = 3, 64, 40, 40, 32, 12
BG = (10, 20, 30)


def _put(ws: Workspace, stage: str, fp: str, arrays: dict, plugin: str = "fake", inputs: dict | None = None,
         extra: dict | None = None, files: dict | None = None, current: bool = True) -> None:
    attrs = {
        "stage": stage,
        "plugin": plugin,
        "plugin_version": "1",
        "params": {"alpha": 1.5, "mode": "x"},
        "inputs": inputs or {},
        "fingerprint": fp,
        "vggtface_version": "0.1.0",
        "created": "2026-12-14T06:00:00+0000",
        "seconds": 0.25,
    }
    with ws.begin(stage, fp, attrs) as pending:
        pending.write(Result(arrays=arrays, attrs=extra or {}, files=files or {}), attrs)
        pending.commit()
    if current:
        ws.set_current(stage, fp, plugin)


def _data() -> dict:
    rng = np.random.default_rng(0)
    uvs = np.zeros((N, 2), np.float32)
    uvs[:, 0] = np.linspace(0, 1, N)
    uvs[:, 1] = np.linspace(1, 0, N)
    uvs[0] = (1.0, 0.0)  # vertex 0 -> pure red
    images = np.empty((V, S, S, 3), np.uint8)
    images[:] = BG
    images[1, :8, :8] = (200, 0, 0)
    depth = np.tile(np.linspace(0.5, 0.9, H * W, dtype=np.float32).reshape(H, W), (V, 1, 1))
    depth[0, 0, 0] = 0.0  # invalid pixel
    conf = np.tile(np.arange(H * W, dtype=np.float32).reshape(H, W) + 1.0, (V, 1, 1))
    points = rng.normal(size=(V, H, W, 3)).astype(np.float32)
    uv = np.zeros((V, HU, HU, 2), np.float32)
    uv[:, 5, 6] = (1.0, 0.0)
    uv[:, 7, 8] = (1.0, 1.0)
    mask = np.ones((V, HU, HU), np.float32)
    mask[:, 7, 8] = 0.0
    mask[:, 9, 9] = 0.5
    tracks = np.full((V, N, 2), 30.5, np.float32)
    tracks[:, 0] = (10.5, 20.5)
    tracks[:, 1] = (35.2, 3.7)
    visible = np.zeros((V, N), bool)
    visible[:, 0] = True
    visible[0, 2:6] = True
    visible[:, 1] = False
    ext = np.tile(np.hstack([np.eye(3), np.zeros((3, 1))]).astype(np.float32), (V, 1, 1))
    ext[:, 2, 3] = np.arange(V, dtype=np.float32) + 1.0
    K = np.tile(np.array([[50, 0, 20], [0, 50, 20], [0, 0, 1]], np.float32), (V, 1, 1))
    verts = rng.normal(size=(N, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6], [6, 7, 8]], np.int32)
    seen = np.ones(N, bool)
    seen[-2:] = False
    return dict(uvs=uvs, images=images, depth=depth, conf=conf, points=points, uv=uv, mask=mask, tracks=tracks,
                visible=visible, ext=ext, K=K, verts=verts, faces=faces, seen=seen)


def build_workspace(path) -> tuple[Workspace, dict]:
    """Every stage but mesh, with known values (geometry has an older second run)."""
    d = _data()
    w = Workspace(path)
    _put(w, "template", "t0", {"vertices": d["verts"], "faces": d["faces"], "uvs": d["uvs"],
                               "regions/mouth_interior": np.array([1, 2], np.int32)})
    _put(w, "frames", "f0", {"images": d["images"], "crop": np.zeros((V, 4), np.float32)},
         extra={"sources": ["a.jpg", "b.jpg", "c.jpg"]})
    geo = {
        "depth": d["depth"],
        "depth_conf": d["conf"],
        "points": d["points"],
        "extrinsic": d["ext"],
        "intrinsic": d["K"],
    }
    _put(w, "geometry", "g-old", {**geo, "depth": d["depth"] * 2}, plugin="oracle", inputs={"frames": "f0"})
    _put(w, "geometry", "g1", geo, plugin="oracle", inputs={"frames": "f0"})
    _put(w, "uv", "u0", {"uv": d["uv"], "mask": d["mask"]}, inputs={"frames": "f0"})
    _put(
        w,
        "tracks",
        "k0",
        {
            "tracks": d["tracks"],
            "visible": d["visible"],
            "uv_distance": np.full((V, N), 0.01, np.float32),
            "points": d["points"][:, 0, :N],
        },
        inputs={"template": "t0", "geometry": "g1", "uv": "u0"},
    )
    _put(
        w,
        "fusion",
        "fu0",
        {"points": d["verts"], "seen": d["seen"]},
        inputs={"template": "t0", "tracks": "k0", "geometry": "g1"},
    )
    report = {"iterations": 7, "rmse_px": {"before": 3.25, "after": 0.5}, "termination": "CONVERGENCE"}
    _put(
        w,
        "solve",
        "s0",
        {"points": d["verts"] + 1, "extrinsic": d["ext"], "intrinsic": d["K"], "inliers": d["visible"]},
        plugin="ceres-ba",
        inputs={"tracks": "k0", "fusion": "fu0", "geometry": "g1", "template": "t0"},
        extra={"report": report},
    )
    return w, d


@pytest.fixture
def ws(tmp_path):
    return build_workspace(tmp_path / "ws")


def _block(text: str, stage: str) -> str:
    return text.split(f"== {stage} ==", 1)[1].split("\n== ", 1)[0]


def test_summary_shapes_ranges_and_not_run(ws):
    w, d = ws
    text = insp.summarize(w)
    stages = [line[3:-3] for line in text.splitlines() if line.startswith("== ")]
    assert stages == ["template", "frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh", "texture"]
    assert "not run" in _block(text, "mesh")
    geo = _block(text, "geometry")
    assert "oracle (version 1)" in geo and "g1" in geo and "0.250" in geo and "2026-12-14T06:00:00" in geo
    assert "frames  f0" in geo  # upstream fingerprint
    assert "alpha  1.5" in geo and "mode   x" in geo
    depth_line = next(line for line in geo.splitlines() if line.strip().startswith("depth "))
    assert "float32" in depth_line and "[3,40,40]" in depth_line and "range [0, 0.9]" in depth_line
    conf_line = next(line for line in geo.splitlines() if line.strip().startswith("depth_conf"))
    assert "range [1, 1600]" in conf_line
    frames = _block(text, "frames")
    assert "uint8" in frames and "[3,64,64,3]" in frames and "range [0, 200]" in frames
    assert "sources" in frames and "a.jpg" in frames
    tracks = _block(text, "tracks")
    vis = next(line for line in tracks.splitlines() if line.strip().startswith("visible"))
    assert f"true {int(d['visible'].sum())}/{V * N}" in vis
    assert "uv_distance" in tracks and "[3,12,3]" in tracks  # every array with its shape
    assert "regions/mouth_interior" in _block(text, "template")
    solve = _block(text, "solve")
    assert '"iterations": 7' in solve and '"after": 0.5' in solve and "CONVERGENCE" in solve
    assert "\x1b[" not in text  # no terminal escapes when piped
    assert text.startswith(f"workspace {w.root}\n")
    assert text.rstrip().endswith("7 of 9 stage(s) with a current artifact, 1.750 s in total")


def test_summary_lists_runs_marks_current_and_one_stage(ws):
    w, _ = ws
    text = insp.summarize(w, "geometry")
    assert text.count("== ") == 1
    runs = [line.strip() for line in text.splitlines() if "g-old" in line or line.strip().startswith("* ")]
    assert any(line.startswith("* g1 ") for line in runs)
    assert any(line.startswith("g-old ") for line in runs)
    assert "2 complete" in text


def test_summary_not_run_everywhere_and_errors(tmp_path):
    w = Workspace(tmp_path / "empty")
    w.fs.makedirs(w.root, exist_ok=True)
    w.set_current("frames", "missing", "auto")
    text = insp.summarize(w)
    assert text.count("not run") == 9
    assert "names missing" in _block(text, "frames")
    with pytest.raises(UserError, match="Unknown stage 'bogus'"):
        insp.summarize(w, "bogus")
    with pytest.raises(UserError, match="does not exist"):
        insp.summarize(Workspace(tmp_path / "nowhere"))


def test_stats_chunked_nonfinite_and_memory_fs(monkeypatch):
    w = Workspace("memory://inspect-test-ws")
    a = np.arange(4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6) - 7.0
    a[2, 1, 1] = np.nan
    a[3, 4, 5] = np.inf  # hides the largest finite candidate (112); 111 remains
    _put(w, "fusion", "m0", {"points": a, "seen": np.array([True, False, True]), "empty": np.zeros((0, 3), np.float32)})
    monkeypatch.setattr(insp, "CHUNK_BYTES", 5 * 6 * 4)  # one view per block
    shapes = []
    blocks = insp._blocks

    def spy(*args):
        for b in blocks(*args):
            shapes.append(b.shape)
            yield b

    monkeypatch.setattr(insp, "_blocks", spy)
    art = w.current("fusion")
    st = insp.array_stats(art, "points")
    assert st["min"] == -7.0 and st["max"] == 111.0 and st["nonfinite"] == 2
    assert shapes == [(1, 5, 6)] * 4
    text = insp.summarize(w, "fusion")
    assert "range [-7, 111]  non-finite 2" in text
    assert "true 2/3 (66.7%)" in text
    assert "empty" in text
