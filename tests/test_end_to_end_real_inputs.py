"""Real photos in: the default pipeline keeps the frames and names what is missing; imported
model outputs in the official VGGTFace layout run to a mesh (issue: real captures in)."""

from __future__ import annotations

import numpy as np
from PIL import Image

from vggtface.artifacts import Workspace
from vggtface.demo import errors_mm, make_synthetic_capture
from vggtface.synth import geometry_observation, load_capture, uv_observation

from tests.helpers import run_cli


def test_default_pipeline_on_real_photos_keeps_frames_and_names_the_missing_weights(shared, tmp_path):
    photos = shared("data", "nersemble_example1")
    template = shared("data", "flame_face", "flame_face_template.ply")
    ws = tmp_path / "ws"
    proc = run_cli(
        ["run", str(photos), "-w", str(ws), "--set", f"template.path={template}"], env={"HF_HUB_OFFLINE": "1"}
    )
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr
    assert err[0].startswith("Error: ") and err[0].endswith(" problems, found before any stage ran:")
    assert (
        "Stage 'geometry'" in err[1] and "huggingface-cli download facebook/VGGT-1B" in err[1]
    )  # all missing pieces at once
    assert any("Stage 'uv'" in line and "vggtface models download pixel3dmm" in line for line in err[2:])
    assert Workspace(ws).current("frames") is None  # refused before the first stage, not after VGGT's minutes
    proc = run_cli(
        ["run", str(photos), "-w", str(ws), "--set", f"template.path={template}", "--until", "frames"],
        env={"HF_HUB_OFFLINE": "1"},
    )
    assert proc.returncode == 0, proc.stderr
    frames = Workspace(ws).current("frames")
    assert frames is not None and frames.shape("images") == (16, 550, 550, 3)
    assert len(frames.attrs["sources"]) == 16
    np.testing.assert_allclose(frames["crop"][0], [0, 126, 550, 1.0])  # centre square of 550 x 802


def _official_layout(capture_dir, root):
    """Write a synthetic capture as the official scripts' preprocessed folder + a VGGT-style npz."""
    cap = load_capture(capture_dir)
    geo = geometry_observation(cap, "none", 0)
    uv = uv_observation(cap, "none", 0)
    for sub in ("mv_image", "uv", "mask"):
        (root / sub).mkdir(parents=True)
    for i in range(cap.views):
        stem = f"cam{i:02d}"
        Image.fromarray(cap.images[i]).save(root / "mv_image" / f"{stem}.png")
        np.save(root / "uv" / f"{stem}_uv.npy", uv["uv"][i])
        np.save(root / "mask" / f"{stem}.npy", uv["mask"][i])
    intrinsic = geo["intrinsic"].copy()
    intrinsic[:, :2, 2] -= 0.5  # VGGT's convention: pixel centres at integers
    np.savez(root / "vggt.npz", depth=geo["depth"], extrinsic=geo["extrinsic"], intrinsic=intrinsic)
    return geo


def test_imported_npz_geometry_and_uv_folder_run_to_a_mesh(tmp_path):
    capture = make_synthetic_capture(tmp_path / "cap", template="procedural", views=8, seed=1)
    root = tmp_path / "official"
    geo = _official_layout(capture, root)
    ws = tmp_path / "ws"
    args = [
        "run",
        str(root),
        "-w",
        str(ws),
        "--set",
        "template=procedural",
        "--set",
        "frames=folder",
        "--set",
        "geometry=npz",
        "--set",
        f"geometry.path={root / 'vggt.npz'}",
        "--set",
        "uv=folder",
        "--set",
        "solve=none",
    ]
    proc = run_cli(args)
    assert proc.returncode == 0, proc.stderr
    w = Workspace(ws)
    np.testing.assert_allclose(w.current("geometry")["intrinsic"], geo["intrinsic"], atol=1e-5)  # +0.5 restored
    assert "mesh.ply" in w.current("mesh").files()
    errs = errors_mm(w, capture)
    assert errs["per_vertex_mean_mm"] < 0.5, errs
