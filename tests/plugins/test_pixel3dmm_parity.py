"""Our Pixel3DMM UV network against vectors recorded from the official code (../shared/reference/pixel3dmm):
every tensor of the tiny configuration within 1e-4, from the Lightning checkpoint and from the
safetensors weights, through the plugin's own loader; the mirror ensemble; and the state-dict
names and shapes of the small and base configurations."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("timm")  # the models extra; CI fails on this skip (.ci/check_skips.py)

TOL = 1e-4


@pytest.fixture(scope="module")
def reference(request):
    from tests.conftest import shared_path

    root = shared_path("reference", "pixel3dmm")
    from safetensors.torch import load_file

    config = json.loads((root / "pixel3dmm_tiny_config.json").read_text())
    return root, load_file(str(root / "pixel3dmm_tiny_io.safetensors")), config


def _trace(net, tar_rgb):
    import torch

    trace: dict = {}
    with torch.no_grad():
        net(tar_rgb, trace=trace)
        trace["uv_map_mirrored_input"] = net(torch.flip(tar_rgb, dims=[3]))
    trace["t_conv3_out_pre_gelu_crop"] = trace.pop("t_conv3_out_pre_gelu")[:, :, 96:160, 96:160]
    return trace


@pytest.mark.parametrize("source", ["lightning-ckpt", "safetensors-weights"])
def test_every_recorded_tensor_within_1e_4(reference, source):
    from vggtface.plugins.pixel3dmm.loader import load_network

    root, io, config = reference
    if source == "lightning-ckpt":
        loaded = load_network(root / "pixel3dmm_tiny.ckpt")
    else:
        loaded = load_network(root / "pixel3dmm_tiny_weights.safetensors", config=config["cfg_as_stored"])
    spec = loaded.spec
    assert (spec.backbone_dim, spec.backbone_depth, spec.backbone_heads) == (48, 2, 3)  # derived, not configured
    assert (spec.embed_dim, spec.num_layers, spec.num_heads, spec.n_views, spec.view_dim) == (16, 2, 4, 2, 8)
    got = _trace(loaded.net, io["tar_rgb"])
    errors = {}
    for name, want in io.items():
        if name in ("tar_rgb", "uv_ensembled01"):
            continue
        assert tuple(got[name].shape) == tuple(want.shape), name
        errors[name] = float((got[name] - want).abs().max())
    assert len(errors) == 11 and max(errors.values()) < TOL, errors
    assert sorted(loaded.skipped) == sorted(
        json.loads((root / "pixel3dmm_small_state_dict_shapes.json").read_text())["not_on_uv_inference_path"])


def test_mirror_ensemble_matches_the_recording(reference):
    from vggtface.plugins.pixel3dmm.ensemble import ensemble_uv, predict_uv
    from vggtface.plugins.pixel3dmm.loader import load_network

    root, io, _ = reference
    want = io["uv_ensembled01"].numpy()
    from_raw = ensemble_uv(io["uv_map"], io["uv_map_mirrored_input"])[0].numpy()
    assert np.abs(from_raw - want).max() < 1e-6
    net = load_network(root / "pixel3dmm_tiny.ckpt").net
    got = predict_uv(net, io["tar_rgb"][:, 0].numpy(), batch_size=1)
    assert got.shape == (1, 512, 512, 2) and np.abs(got[0] - want).max() < TOL


def test_stored_config_read_without_omegaconf_equals_the_recorded_one(reference):
    from vggtface.plugins.pixel3dmm.checkpoint import read_weights

    root, _, config = reference
    cfg, weights = read_weights(root / "pixel3dmm_tiny.ckpt")
    assert cfg == config["cfg_as_stored"] and len(weights) == 94


@pytest.mark.parametrize("size", ["small", "base"])
def test_state_dict_names_and_shapes_equal_the_official(reference, size):
    from vggtface.plugins.pixel3dmm.loader import build_empty, is_skipped
    from vggtface.plugins.pixel3dmm.spec import spec_from_config

    root = reference[0]
    shapes = json.loads((root / f"pixel3dmm_{size}_state_dict_shapes.json").read_text())
    cfg = json.loads((root / f"pixel3dmm_{size}_config.json").read_text())["cfg"]
    net = build_empty(spec_from_config(cfg))  # the meta device: names and shapes, no memory
    ours = {f"net.{k}": list(v.shape) for k, v in net.state_dict().items()}
    assert all(v.is_meta for v in net.state_dict().values())
    unread = set(shapes["not_on_uv_inference_path"])
    assert {k: v for k, v in shapes["state_dict"].items() if k not in unread} == ours
    assert unread == {k for k in shapes["state_dict"] if is_skipped(k)}
    assert sum(np.prod(v) for v in ours.values()) + sum(
        np.prod(shapes["state_dict"][k]) for k in unread if k.startswith("net.")) == shapes["num_elements_net"]
