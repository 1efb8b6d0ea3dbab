"""The geometry plugins vggt / vggt-pointmap: params, availability, fingerprint resources,
preprocessing, the +0.5 pixel convention, and a full run on a tiny checkpoint the test writes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from vggtface.geometry import project_views, unproject_depth, unproject_depths
from vggtface.errors import UserError
from vggtface.plugins.vggt import plugin as P
from vggtface.plugins.vggt.preprocess import target_size
from vggtface.plugins.vggt.runtime import to_project_intrinsics
from vggtface.stages.geometry import CONTRACT


class FakeArtifact:
    """The read-only artifact interface run() uses."""

    def __init__(self, arrays, attrs=None):
        self._arrays, self.attrs = arrays, attrs or {}

    def __getitem__(self, name):
        return self._arrays[name]

    def __contains__(self, name):
        return name in self._arrays

    def shape(self, name):
        return tuple(self._arrays[name].shape)

    def names(self):
        return list(self._arrays)


def test_plugin_module_imports_without_torch():
    code = "import sys, vggtface.plugins.vggt.plugin; print('torch' in sys.modules, 'huggingface_hub' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def test_params_defaults_and_validation():
    p = P.VGGTParams()
    assert (p.weights, p.hub_repo, p.preset, p.dtype, p.device, p.image_size) == (
        "hub", "facebook/VGGT-1B", "vggt-1b", "auto", "auto", 518,
    )
    for field in P.VGGTParams.model_fields.values():
        assert field.description
    with pytest.raises(ValidationError):
        P.VGGTParams(image_size=500)
    with pytest.raises(ValidationError):
        P.VGGTParams(hub_repo="someone/else")
    with pytest.raises(ValidationError):
        P.VGGTParams(unknown=1)


def test_licence_names_both_weight_sets():
    assert "non-commercial" in P.VGGTGeometry.licence and "VGGT-1B-Commercial" in P.VGGTGeometry.licence


def test_resources_hub_identity_and_preset():
    res = P.VGGTGeometry().resources(P.VGGTParams())
    assert res == {
        "weights": "hf:facebook/VGGT-1B@860abec7937da0a4c03c41d3c269c366e82abdf9/model.safetensors",
        "preset": "vggt-1b",
    }
    other = P.VGGTGeometry().resources(P.VGGTParams(filename="model.pt", revision="abc"))
    assert other["weights"] == "hf:facebook/VGGT-1B@abc/model.pt"


def test_hub_weights_are_declared_for_the_runner_and_a_local_file_is_checked(tmp_path, monkeypatch):
    from vggtface import downloads

    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    plugin = P.VGGTGeometry()
    assert plugin.availability(P.VGGTParams()) is None  # missing hub weights: the runner fetches them or says why not
    (wf,) = plugin.weights(P.VGGTParams())
    rev = "860abec7937da0a4c03c41d3c269c366e82abdf9"
    assert (wf.hub_repo, wf.hub_revision, wf.hub_filename) == ("facebook/VGGT-1B", rev, "model.safetensors")
    assert wf.group == "vggt" and wf.size == 5_000_000_000 and "CC BY-NC 4.0" in wf.licence
    assert wf.local_param == "geometry.weights"
    assert downloads.file_path(wf) == (tmp_path / "hf" / "hub" / "models--facebook--VGGT-1B" / "snapshots"
                                       / "860abec7937da0a4c03c41d3c269c366e82abdf9" / "model.safetensors")
    why = downloads.refusal(wf, "HF_HUB_OFFLINE is set")
    assert "huggingface-cli download facebook/VGGT-1B model.safetensors --revision 860abec" in why
    (commercial,) = plugin.weights(P.VGGTParams(hub_repo="facebook/VGGT-1B-Commercial"))
    assert commercial.name == "vggt-1b-commercial" and commercial.hub_revision == "main"
    assert "VGGT License" in commercial.licence
    missing = tmp_path / "none.safetensors"
    assert plugin.weights(P.VGGTParams(weights=str(missing))) == []  # the user's file: not downloaded
    assert str(missing) in plugin.availability(P.VGGTParams(weights=str(missing)))


def test_target_size_long_side_518_multiple_of_14():
    assert target_size(1024, 1024) == (518, 518)
    assert target_size(1080, 1920) == (294, 518)
    assert target_size(1920, 1080) == (518, 294)
    assert all(s % 14 == 0 for s in target_size(777, 1333))


def test_intrinsics_shift_and_unprojection_use_half_pixel_centres():
    """Unprojected pixel centres project back to (c + 0.5, r + 0.5) with the converted K."""
    rng = np.random.default_rng(0)
    v, h, w = 2, 6, 8
    k_vggt = np.array([[[10.0, 0, w / 2], [0, 11.0, h / 2], [0, 0, 1]]] * v)
    k = to_project_intrinsics(k_vggt)
    assert np.allclose(k[:, :2, 2], [[w / 2 + 0.5, h / 2 + 0.5]] * v)
    assert np.allclose(k[:, [0, 1], [0, 1]], k_vggt[:, [0, 1], [0, 1]])
    angle = 0.3
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    extr = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([rot, [[0.1], [-0.2], [0.3]]])])
    depth = rng.uniform(1.0, 3.0, size=(v, h, w)).astype(np.float32)
    pts = unproject_depths(depth, k, extr)
    assert np.allclose(pts, np.stack([unproject_depth(d, ki, e) for d, ki, e in zip(depth, k, extr)]), atol=1e-5)
    for i in range(v):
        px, z = project_views(pts[i].reshape(-1, 3), k[i : i + 1], extr[i : i + 1])
        cols, rows = np.meshgrid(np.arange(w), np.arange(h))
        assert np.allclose(px[0], np.stack([cols + 0.5, rows + 0.5], -1).reshape(-1, 2), atol=1e-4)
        assert np.allclose(z[0], depth[i].reshape(-1), atol=1e-5)


import torch  # noqa: E402 (a required dependency: never skipped)


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from safetensors.torch import save_file

    from vggtface.plugins.vggt.config import PRESETS
    from vggtface.plugins.vggt.model import build_model, init_random_

    model = init_random_(build_model(PRESETS["tiny"], point_head=True), seed=7)
    with torch.no_grad():  # fields of view well inside (0, pi): finite focal lengths
        model.camera_head.pose_branch.fc2.bias[7:] = 1.2
    path = tmp_path_factory.mktemp("vggt") / "tiny.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    return path, model


def _frames(v=3, s=40):
    rng = np.random.default_rng(1)
    return {"frames": FakeArtifact({"images": rng.integers(0, 256, size=(v, s, s, 3), dtype=np.uint8)})}


def test_run_writes_the_geometry_contract(tiny_checkpoint):
    path, model = tiny_checkpoint
    params = P.VGGTParams(weights=str(path), preset="tiny", image_size=56, device="cpu", frames_chunk=1)
    inputs = _frames()
    result = P.VGGTGeometry().run(inputs, params)
    CONTRACT.validate(result, inputs, "vggt")
    a = result.arrays
    assert a["depth"].shape == (3, 56, 56) and a["points"].shape == (3, 56, 56, 3)
    assert np.allclose(a["intrinsic"][:, :2, 2], 28.5)
    # the same numbers as the network itself, in VGGT's convention
    from vggtface.plugins.vggt.preprocess import prepare_images

    with torch.inference_mode():
        out = model.eval()(prepare_images(inputs["frames"]["images"], 56)[None], frames_chunk=None)
    assert np.allclose(a["depth"], out["depth"][0, ..., 0].numpy(), rtol=1e-5)
    assert np.allclose(a["intrinsic"][:, :2, 2] - 0.5, out["intrinsic"][0, :, :2, 2].numpy())
    # points are the depth branch: they reproject onto their pixel centres at their depth
    for i in range(3):
        px, z = project_views(a["points"][i].reshape(-1, 3), a["intrinsic"][i : i + 1], a["extrinsic"][i : i + 1])
        cols, rows = np.meshgrid(np.arange(56), np.arange(56))
        assert np.allclose(px[0], np.stack([cols + 0.5, rows + 0.5], -1).reshape(-1, 2), atol=2e-3)
        assert np.allclose(z[0], a["depth"][i].reshape(-1), rtol=1e-4)
    backbone = result.attrs["backbone"]
    assert backbone["weights"].startswith("sha256:") and backbone["resolution"] == [56, 56]
    assert backbone["weights_dtype"] == "float32" and backbone["autocast"] is None


def test_pointmap_plugin_uses_the_point_head(tiny_checkpoint):
    path, model = tiny_checkpoint
    params = P.VGGTParams(weights=str(path), preset="tiny", image_size=56, device="cpu")
    inputs = _frames(v=2)
    result = P.VGGTPointMapGeometry().run(inputs, params)
    CONTRACT.validate(result, inputs, "vggt-pointmap")
    from vggtface.plugins.vggt.preprocess import prepare_images

    with torch.inference_mode():
        out = model.eval()(prepare_images(inputs["frames"]["images"], 56)[None])
    assert np.allclose(result.arrays["points"], out["world_points"][0].numpy(), rtol=1e-5, atol=1e-6)
    assert result.arrays["points_conf"].shape == (2, 56, 56)


def test_run_errors_are_user_errors(tiny_checkpoint, tmp_path):
    path, _ = tiny_checkpoint
    with pytest.raises(UserError, match="Parameter 'preset'"):
        P.VGGTGeometry().run(_frames(), P.VGGTParams(weights=str(path), preset="huge"))
    with pytest.raises(UserError, match="does not match the network"):
        P.VGGTGeometry().run(_frames(), P.VGGTParams(weights=str(path), preset="vggt-1b", device="cpu"))
    if not torch.cuda.is_available():
        with pytest.raises(UserError, match="no CUDA GPU"):
            P.VGGTGeometry().run(_frames(), P.VGGTParams(weights=str(path), preset="tiny", device="cuda"))


def test_precision_and_device_choice():
    from vggtface.device import pick_device
    from vggtface.plugins.vggt.runtime import pick_precision

    assert pick_precision("auto", "cpu") == (torch.float32, None)
    assert pick_precision("float32", "cuda") == (torch.float32, None)
    assert pick_precision("bfloat16", "cpu") == (torch.bfloat16, None)
    if not torch.cuda.is_available():
        assert pick_device("auto") in ("cpu", "mps")
        with pytest.raises(UserError, match="no CUDA GPU"):
            pick_device("cuda")
