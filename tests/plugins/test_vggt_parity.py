"""Parity of the own VGGT implementation with the official one (recorded reference vectors).

The reference directory comes from VGGTFACE_VGGT_REFERENCE (default: the shared
reference/vggt). Nothing about the configuration's sizes is assumed here: everything is read
from its config JSON and the recorded tensors.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import pytest

import torch  # noqa: E402 (a required dependency: never skipped)
from safetensors.torch import load_file  # noqa: E402

from vggtface.geometry import unproject_depths  # noqa: E402
from vggtface.plugins.vggt.config import PRESETS, load_config  # noqa: E402
from vggtface.plugins.vggt.model import build_model  # noqa: E402
from vggtface.plugins.vggt.runtime import to_project_intrinsics  # noqa: E402
from vggtface.plugins.vggt.weights import load_into  # noqa: E402

REL_TOL = 1e-4


@pytest.fixture
def reference_dir(shared) -> Path:
    env = os.environ.get("VGGTFACE_VGGT_REFERENCE")
    if env:
        path = Path(env)
        if not path.is_dir():
            pytest.skip(f"VGGTFACE_VGGT_REFERENCE={env} is not a directory")
        return path
    return shared("reference", "vggt")


def _file(directory: Path, name: str) -> Path:
    path = directory / name
    if not path.exists():
        pytest.skip(f"reference file missing: {path}")
    return path


@pytest.fixture
def reference(reference_dir):
    return _run_reference(str(reference_dir))


@functools.lru_cache(maxsize=2)
def _run_reference(directory: str):
    """Load the recorded config + weights strictly and run both inference modes (once per directory)."""
    reference_dir = Path(directory)
    cfg = load_config(_file(reference_dir, "vggt_tiny_config.json"))
    io = load_file(_file(reference_dir, "vggt_tiny_io.safetensors"))
    weights = _file(reference_dir, "vggt_tiny_weights.safetensors")
    with_points = cfg.point_head is not None and "world_points" in io
    model = build_model(cfg, point_head=with_points)
    load_into(model, weights)  # strict by name for every built module
    model.eval()
    with torch.inference_mode():
        full = model(io["images"], keep_all=True, frames_chunk=None, all_poses=True, return_tokens=True)
        lean = model(io["images"], keep_all=False, frames_chunk=1)
    return cfg, io, full, lean


def assert_close(actual, expected, name: str) -> None:
    actual = torch.as_tensor(actual).float()
    expected = torch.as_tensor(expected).float()
    assert actual.shape == expected.shape, f"{name}: shape {list(actual.shape)} != {list(expected.shape)}"
    scale = float(expected.abs().max())
    err = float((actual - expected).abs().max())
    assert err <= REL_TOL * max(scale, 1e-12), f"{name}: max error {err:.3g} vs scale {scale:.3g}"


def test_aggregator_tokens_match(reference):
    cfg, io, full, _ = reference
    keys = sorted(k for k in io if k.startswith("aggregated_tokens_"))
    assert keys, "the reference holds no aggregator tokens"
    for key in keys:
        layer = int(key.rsplit("_", 1)[1])
        assert_close(full["tokens"][layer], io[key], key)


def test_pose_encodings_and_cameras_match(reference):
    cfg, io, full, lean = reference
    poses = io["pose_enc"]
    assert len(full["pose_enc_list"]) == poses.shape[0] == cfg.camera_head.num_iterations
    for i in range(poses.shape[0]):
        assert_close(full["pose_enc_list"][i], poses[i], f"pose_enc[{i}]")
    assert_close(full["extrinsic"], io["extrinsic"], "extrinsic")
    assert_close(full["intrinsic"], io["intrinsic"], "intrinsic")
    assert_close(lean["pose_enc"], poses[-1], "pose_enc (lean mode)")


def test_depth_and_confidence_match(reference):
    _, io, full, lean = reference
    for mode, out in (("keep-all", full), ("lean, chunked", lean)):
        assert_close(out["depth"], io["depth"], f"depth ({mode})")
        assert_close(out["depth_conf"], io["depth_conf"], f"depth_conf ({mode})")


def test_point_head_matches(reference):
    cfg, io, full, lean = reference
    if "world_points" not in full:
        pytest.skip("this reference configuration has no point head")
    assert_close(full["world_points"], io["world_points"], "world_points")
    assert_close(full["world_points_conf"], io["world_points_conf"], "world_points_conf")
    assert_close(lean["world_points"], io["world_points"], "world_points (lean mode)")


def test_points_from_depth_match_with_half_pixel_convention(reference):
    """The reference unprojected pixel (c, r) at (c, r) with VGGT's principal point (W/2, H/2).

    Here the pixel sits at (c + 0.5, r + 0.5) and the principal point at (W/2 + 0.5, H/2 + 0.5),
    so x - cx is the same number in both conventions and the points must agree.
    """
    _, io, _, _ = reference
    depth = io["depth"].numpy()[..., 0].reshape(-1, *io["depth"].shape[2:4])
    extr = io["extrinsic"].numpy().reshape(-1, 3, 4)
    intr = to_project_intrinsics(io["intrinsic"].numpy().reshape(-1, 3, 3))
    points = unproject_depths(depth, intr, extr)
    expected = io["points_from_depth"].numpy().reshape(points.shape)
    assert_close(points, expected, "points_from_depth")


def test_released_preset_has_the_checkpoint_names_and_shapes(reference_dir):
    with open(_file(reference_dir, "vggt_1b_state_dict_shapes.json"), encoding="utf-8") as fh:
        reference_shapes = {k: tuple(v) for k, v in json.load(fh).items()}
    model = build_model(PRESETS["vggt-1b"], point_head=True)  # meta device: no memory
    ours = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    built = tuple(sorted({k.split(".", 1)[0] + "." for k in ours}))
    assert built == ("aggregator.", "camera_head.", "depth_head.", "point_head.")
    theirs = {k: v for k, v in reference_shapes.items() if k.startswith(built)}
    assert sorted(set(theirs) - set(ours)) == []
    assert sorted(set(ours) - set(theirs)) == []
    assert {k: v for k, v in ours.items() if theirs[k] != v} == {}
    # the depth-branch build (the default plugin) is the same minus the point head
    lean = build_model(PRESETS["vggt-1b"], point_head=False)
    assert all(not k.startswith("point_head.") for k in lean.state_dict())
