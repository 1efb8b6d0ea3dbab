"""uv=pixel3dmm: our UV network's loading (strict keys, refusals, safe unpickling, safetensors),
the mirror ensemble and batching, precision, and the plugin end to end on a small random checkpoint
(tests/pixel3dmm_support.py). Parity with the official network: test_pixel3dmm_parity.py."""

from __future__ import annotations

import pickle
import sys

import numpy as np
import pytest

from vggtface.errors import UserError
from vggtface.plugins.pixel3dmm.ensemble import MIRROR_U_OFFSET, predict_uv
from vggtface.plugins.pixel3dmm.plugin import Pixel3DMMUV
from vggtface.plugins.pixel3dmm.preprocess import network_input
from vggtface.stages.uv import CONTRACT

from tests.helpers import run_cli
from tests.pixel3dmm_support import tiny_cfg, tiny_state, write_tiny_checkpoint

pytest.importorskip("timm")  # the models extra; CI fails on this skip (.ci/check_skips.py)


def _analytic(x):
    """A known per-image function of tar_rgb [B,1,H,W,3] -> [B,1,2,H,W] (u: column ramp + red, v: blue)."""
    import torch

    w = x.shape[3]
    ramp = (torch.arange(w, dtype=x.dtype) + 0.5) / w * 2 - 1
    u = 0.3 * ramp.view(1, 1, 1, w).expand(x.shape[0], 1, x.shape[2], w) + 0.2 * x[..., 0]
    v = 3.0 * (x[..., 2] - 0.5)
    return torch.stack([u, v], dim=2)


def _reference_ensemble(x: np.ndarray) -> np.ndarray:
    """The official mirror ensemble written out in numpy for :func:`_analytic`."""
    import torch

    def f(im):
        return _analytic(torch.from_numpy(np.ascontiguousarray(im))[:, None])[:, 0].permute(0, 2, 3, 1).numpy()

    direct, back = f(x), f(x[:, :, ::-1])[:, :, ::-1].copy()
    back[..., 0] = MIRROR_U_OFFSET - back[..., 0]
    return np.clip(((direct + back) / 2 + 1) / 2, 0, 1)


def test_mirror_ensemble_and_batches_on_the_batch_axis():
    calls = []

    def net(x):
        calls.append(tuple(x.shape))
        return _analytic(x)

    x = np.random.default_rng(0).random((3, 16, 16, 3)).astype(np.float32)
    got = predict_uv(net, x, batch_size=2)
    np.testing.assert_allclose(got, _reference_ensemble(x), atol=1e-6)
    c = (np.arange(16) + 0.5) / 16 * 2 - 1  # closed form: red cancels in u, the ramp and half the offset stay
    u = np.broadcast_to((0.3 * c + MIRROR_U_OFFSET / 2 + 1) / 2, (3, 16, 16))
    np.testing.assert_allclose(got[..., 0], u, atol=1e-6)
    assert got.shape == (3, 16, 16, 2) and got.dtype == np.float32
    assert calls == [(4, 1, 16, 16, 3), (2, 1, 16, 16, 3)]  # views on B (one per sample), direct + mirrored together


def test_without_ensemble_values_are_clamped():
    x = np.random.default_rng(1).random((2, 8, 8, 3)).astype(np.float32)
    got = predict_uv(_analytic, x, mirror=False)
    raw = _analytic(__import__("torch").from_numpy(x)[:, None])[:, 0].permute(0, 2, 3, 1).numpy()
    np.testing.assert_allclose(got, np.clip((raw + 1) / 2, 0, 1), atol=1e-6)
    assert got.max() == 1.0 and got.min() == 0.0  # v reaches beyond [-1, 1] at both ends


def test_network_input_float_then_bilinear():
    import cv2

    imgs = np.random.default_rng(0).integers(0, 256, (2, 20, 20, 3), dtype=np.uint8)
    x = network_input(imgs, 32)
    want = cv2.resize(imgs[1].astype(np.float32) / 255.0, (32, 32), interpolation=cv2.INTER_LINEAR)
    assert x.shape == (2, 32, 32, 3) and x.dtype == np.float32
    np.testing.assert_allclose(x[1], want, atol=1e-7)
    np.testing.assert_array_equal(network_input(imgs, 20), imgs.astype(np.float32) / 255.0)
    with pytest.raises(ValueError):
        network_input(imgs[:, :, :10], 32)


# the configuration ------------------------------------------------------------------------------
@pytest.mark.parametrize("flag, value", [
    ("use_uv_enc", True), ("use_plucker", True), ("prior_input", True), ("n_facial_components", 6),
    ("conv_dec", False), ("feature_map_type", "FaRL"), ("prediction_type", ["normals"]),
    ("prediction_type", ["pos_map", "uv_map"]),
])
def test_configs_off_the_uv_path_are_refused_naming_the_flag(flag, value):
    from vggtface.plugins.pixel3dmm.spec import refusal, spec_from_config

    cfg = tiny_cfg(**{flag: value})
    why = refusal(cfg)
    assert why and f"model.{flag} = {value!r}" in why and why.count(". ") == 0 and why.endswith(".")
    with pytest.raises(UserError, match=f"model.{flag}"):
        spec_from_config(cfg)
    assert refusal(tiny_cfg()) is None
    assert refusal(tiny_cfg(prediction_type="uv_map,normals")) is None  # later types leave uv at channels 0..1


def test_backbone_head_rule():
    from vggtface.plugins.pixel3dmm.spec import backbone_heads

    small = "vit_small_patch16_224.dino"
    assert backbone_heads(small, 384) == 6  # the named model's own
    assert backbone_heads("vit_base_patch16_224.dino", 768) == 12
    assert backbone_heads(small, 768) == 12 and backbone_heads(small, 1024) == 16  # 64-wide heads
    assert backbone_heads(small, 48) == 3  # the recorded tiny configuration: 16-wide heads
    with pytest.raises(UserError, match="not a multiple of 16"):
        backbone_heads(small, 40)


def test_sizes_follow_the_weights_and_overrides_reach_timm():
    from vggtface.plugins.pixel3dmm.loader import build_network

    cfg = tiny_cfg(embedding_dim=999, num_layers=7)  # the weights' widths and depths win over the config's
    loaded = build_network(cfg, tiny_state(tiny_cfg(), seed=1))
    s = loaded.spec
    assert (s.backbone_dim, s.backbone_depth, s.backbone_heads) == (48, 1, 3)
    assert (s.embed_dim, s.num_layers, s.num_heads, s.n_views, s.view_dim, s.prediction_dim) == (16, 1, 2, 2, 4, 2)
    assert s.backbone_overrides() == {"embed_dim": 48, "depth": 1, "num_heads": 3}
    vit = loaded.net.img_encoder.model
    assert vit.blocks[0].attn.num_heads == 3 and vit.norm.eps == 1e-6
    assert loaded.net.vol_decoder.layers[0].norm1.eps == 1e-5
    assert loaded.skipped == ["net.vol_decoder.norm.bias", "net.vol_decoder.norm.weight", "vertex_weight_mask"]
    assert not loaded.net.training and not any(p.requires_grad for p in loaded.net.parameters())


def test_keys_on_the_path_load_strictly():
    import torch

    from vggtface.plugins.pixel3dmm.loader import build_network

    cfg, state = tiny_cfg(), tiny_state(tiny_cfg())
    for key in ("net.vol_decoder.layers.0.self_attn2.in_proj_weight", "net.view_embed", "net.t_conv2.bias"):
        with pytest.raises(UserError, match=f"lacks the tensor\\(s\\) {key}"):
            build_network(cfg, {k: v for k, v in state.items() if k != key})
    with pytest.raises(UserError, match="net.vol_decoder.layers.0.self_attn.in_proj_bias"):
        build_network(cfg, {**state, "net.vol_decoder.layers.0.self_attn.in_proj_bias": torch.zeros(48)})
    with pytest.raises(UserError, match=r"net.t_conv1.bias of shape \[15\], expected \[16\]"):
        build_network(cfg, {**state, "net.t_conv1.bias": torch.zeros(15)})
    extra = {"net.dir_norm.norm.weight": torch.ones(48), "net.uv_enc_mlp.1.weight": torch.ones(48, 24)}
    assert set(extra) <= set(build_network(cfg, {**state, **extra}).skipped)
    with pytest.raises(UserError, match="net.view_embed"):  # n_views 1 has no view slots
        build_network({**cfg, "n_views": 1}, state)


def test_loaded_weights_are_the_files():
    import torch

    from vggtface.plugins.pixel3dmm.loader import build_network

    state = tiny_state(tiny_cfg(), seed=3)
    net = build_network(tiny_cfg(), state).net
    ours = net.state_dict()
    assert all(torch.equal(ours[k[4:]], v) for k, v in state.items() if k.startswith("net.") and k[4:] in ours)
    x = torch.rand(2, 1, 512, 512, 3)
    with torch.no_grad():
        both = net(x)
        one = net(x[1:])
    assert both.shape == (2, 1, 2, 512, 512) and torch.isfinite(both).all()
    torch.testing.assert_close(both[1:], one, atol=1e-5, rtol=0)  # images on B are independent
    with pytest.raises(ValueError, match="512,512,3"):
        net(torch.rand(1, 1, 256, 256, 3))


# safe reading ------------------------------------------------------------------------------------
class _WritesAFile:
    """A pickle payload: unpickling it calls open(path, 'w'), creating the file."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")  # torch on the hand-made pickle, not ours
def test_a_pickle_that_would_run_code_is_refused_without_running_it(tmp_path):
    import torch

    from vggtface.plugins.pixel3dmm.checkpoint import read_weights

    marker = tmp_path / "pwned.txt"
    ckpt = tmp_path / "uv.ckpt"
    torch.save({"hyper_parameters": {"cfg": tiny_cfg()}, "state_dict": {}, "callbacks": _WritesAFile(marker)}, ckpt)
    raw2, raw4 = tmp_path / "raw2.ckpt", tmp_path / "raw4.ckpt"  # plain pickles, protocols 2 and 4
    raw2.write_bytes(pickle.dumps(_WritesAFile(marker), protocol=2))
    raw4.write_bytes(pickle.dumps(_WritesAFile(marker), protocol=4))
    for path in (ckpt, raw2, raw4):
        with pytest.raises(UserError) as err:
            read_weights(path)
        assert str(path) in str(err.value) and "uv.trust_checkpoint=true" in str(err.value)
        assert not marker.exists()
        assert path == raw4 or "pickles 'io.open'" in str(err.value) or "pickles 'builtins.open'" in str(err.value)
    proc = run_cli(["models", "convert", str(ckpt), str(tmp_path / "out.safetensors")])
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and str(ckpt) in proc.stderr, proc.stderr
    assert not marker.exists() and not (tmp_path / "out.safetensors").exists()
    torch.load(str(ckpt), weights_only=False)  # the payload is live: a full unpickle does run it
    assert marker.exists()


def test_omegaconf_config_is_read_without_omegaconf_as_plain_values():
    from vggtface.plugins.pixel3dmm.checkpoint import (_StoredDict, _StoredList, _StoredValue, plain_config,
                                                       resolve_interpolations)

    def value(v):
        node = _StoredValue()
        node.__setstate__({"_metadata": None, "_parent": None, "_val": v})
        return node

    lst, cfg = _StoredList(), _StoredDict()
    lst.__setstate__({"_content": [value("uv_map")]})
    cfg.__setstate__({"_content": {"n_views": value(2), "model": {"prediction_type": lst},
                                   "dir": value("logs/${n_views}")}})
    want = {"n_views": 2, "model": {"prediction_type": ["uv_map"]}, "dir": "logs/2"}
    assert resolve_interpolations(plain_config(cfg)) == want
    assert resolve_interpolations({"a": {"b": 3, "c": "${.b}"}, "d": "${a.b}", "e": "${oc.env:X}"}) == \
        {"a": {"b": 3, "c": 3}, "d": 3, "e": "${oc.env:X}"}


def test_convert_to_safetensors_and_load_it(tmp_path):
    import torch
    from safetensors import safe_open

    from vggtface.plugins.pixel3dmm.checkpoint import read_weights
    from vggtface.plugins.pixel3dmm.loader import load_network

    ckpt = write_tiny_checkpoint(tmp_path / "uv.ckpt", seed=4)
    out = tmp_path / "conv" / "uv.safetensors"
    proc = run_cli(["models", "convert", str(ckpt), str(out)])
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out}" in proc.stdout and "checked: it loads as uv=pixel3dmm" in proc.stdout
    with safe_open(str(out), framework="pt") as fh:
        assert fh.metadata()["format"] == "vggtface-pixel3dmm-uv"
    cfg, weights = read_weights(out)
    assert cfg == tiny_cfg() and len(weights) == len(torch.load(str(ckpt))["state_dict"])
    x = torch.rand(1, 1, 512, 512, 3)
    with torch.no_grad():
        a, b = load_network(ckpt).net(x), load_network(out).net(x)
    assert torch.equal(a, b)
    refused = tmp_path / "uv_enc.ckpt"  # the right tensors, a config off the RGB-to-UV path
    torch.save({"hyper_parameters": {"cfg": tiny_cfg(use_uv_enc=True)}, "state_dict": tiny_state(tiny_cfg())}, refused)
    with pytest.raises(UserError, match="model.use_uv_enc = True"):
        Pixel3DMMUV.convert_checkpoint(str(refused), str(tmp_path / "refused.safetensors"))
    assert not (tmp_path / "refused.safetensors").exists()  # checked before anything is written
    with pytest.raises(UserError, match="must end in .safetensors"):
        Pixel3DMMUV.convert_checkpoint(str(ckpt), str(tmp_path / "x.bin"))
    bare = tmp_path / "bare.safetensors"
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in weights.items()}, str(bare))
    with pytest.raises(UserError, match="stores no Pixel3DMM config"):
        load_network(bare)
    assert load_network(bare, config=cfg).spec == load_network(out).spec



def test_convert_refuses_files_that_are_no_checkpoint_and_outputs_it_cannot_write(tmp_path):
    """Through the installed CLI: a text file, an empty file and a folder as the checkpoint, and
    an output under a file or on a read-only path, each one sentence (never a traceback), with
    nothing left at the output."""
    from tests.cli_support import installed_all, one_sentence

    ckpt = write_tiny_checkpoint(tmp_path / "uv.ckpt", seed=4)
    (tmp_path / "page.ckpt").write_text("<html>not found</html>")
    (tmp_path / "empty.ckpt").write_bytes(b"")
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "out.safetensors"
    cases = [
        ([tmp_path / "page.ckpt", out], ("page.ckpt", "neither a zip archive nor a pickle")),
        ([tmp_path / "empty.ckpt", out], ("empty.ckpt", "is empty")),
        ([tmp_path, out], ("is a folder",)),
        ([ckpt, tmp_path / "afile" / "out.safetensors"], ("Cannot write the output", "afile")),
        ([ckpt, "/proc/vggtface-x/out.safetensors"], ("Cannot write the output", "/proc/vggtface-x")),
    ]
    for (args, words), proc in zip(cases, installed_all([["models", "convert", *a] for a, _ in cases])):
        one_sentence(proc, *words)
    assert not list(tmp_path.glob("out.safetensors*"))


# the plugin --------------------------------------------------------------------------------------
class _Frames:
    def __init__(self, images, sources):
        self._images = images
        self.attrs = {"sources": sources}

    def __getitem__(self, k):
        return self._images

    def shape(self, k):
        return self._images.shape


def test_plugin_runs_the_checkpoint_once_per_process(tmp_path, monkeypatch):
    import torch

    from vggtface import model_cache
    from vggtface.plugins.pixel3dmm.loader import load_network

    ckpt = write_tiny_checkpoint(tmp_path / "uv.ckpt", seed=5)
    monkeypatch.setenv("PIXEL3DMM_UV_CKPT", str(ckpt))
    model_cache.clear()
    before = model_cache.load_counts().get("pixel3dmm", 0)
    imgs = np.random.default_rng(3).integers(0, 256, (3, 40, 40, 3), dtype=np.uint8)
    plugin = Pixel3DMMUV()
    params = plugin.Params(mask="none", device="cpu", batch_size=2)
    assert plugin.availability(params) is None and plugin.resources(params)["checkpoint"].startswith("size:")
    frames = _Frames(imgs, ["a.png", "b.png", "c.png"])
    res = plugin.run({"frames": frames}, params)
    CONTRACT.validate(res, {"frames": frames}, "pixel3dmm")
    net = load_network(ckpt).net
    x = torch.from_numpy(network_input(imgs, 512))[:, None]
    with torch.no_grad():
        from vggtface.plugins.pixel3dmm.ensemble import ensemble_uv

        want = ensemble_uv(net(x), net(torch.flip(x, dims=[3]))).numpy()
    np.testing.assert_allclose(res.arrays["uv"], want, atol=1e-5)
    assert res.arrays["uv"].shape == (3, 512, 512, 2) and res.attrs["precision"] == "float32"
    np.testing.assert_array_equal(res.arrays["mask"], np.ones((3, 512, 512), np.float32))
    plugin.run({"frames": frames}, params)
    assert model_cache.load_counts()["pixel3dmm"] == before + 1  # the second run reused the loaded network
    with pytest.raises(UserError, match="uv.precision=float16 needs a CUDA"):
        plugin.run({"frames": frames}, plugin.Params(mask="none", device="cpu", precision="float16"))


def test_bfloat16_autocast_on_cpu_stays_close_to_float32(tmp_path):
    from vggtface.plugins.pixel3dmm.loader import load_network

    net = load_network(write_tiny_checkpoint(tmp_path / "uv.ckpt", seed=6)).net
    x = network_input(np.random.default_rng(4).integers(0, 256, (1, 512, 512, 3), dtype=np.uint8))
    f32 = predict_uv(net, x, precision="float32")
    bf16 = predict_uv(net, x, precision="bfloat16")
    diff = float(np.abs(bf16 - f32).max())
    assert bf16.dtype == np.float32 and 0 < diff < 0.05, diff  # autocast really ran, and stayed near float32


def test_missing_checkpoint_and_timm_messages(tmp_path, monkeypatch):
    import importlib.util

    from vggtface.plugins.pixel3dmm import loader

    monkeypatch.delenv("PIXEL3DMM_UV_CKPT", raising=False)
    monkeypatch.delenv("PIXEL3DMM_CODE_BASE", raising=False)
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    assert loader.checkpoint_path("") == loader.cache_checkpoint() == tmp_path / "cache" / "models" / (
        "pixel3dmm"
    ) / "uv.ckpt"
    assert loader.availability("") is None  # the runner fetches the user cache's file (or says why not)
    missing = tmp_path / "x.ckpt"
    first, fix = loader.availability(str(missing)).split("\n")
    assert first == f"The Pixel3DMM checkpoint {missing} does not exist."
    assert fix.startswith("To fix: `vggtface models download pixel3dmm`")
    with pytest.raises(UserError, match="does not exist"):  # a run that reaches the network without the file
        Pixel3DMMUV().run({"frames": _Frames(np.zeros((2, 8, 8, 3), np.uint8), [])}, Pixel3DMMUV.Params(mask="none"))
    monkeypatch.setenv("PIXEL3DMM_CODE_BASE", str(tmp_path))
    assert loader.checkpoint_path("") == tmp_path / "pretrained_weights" / "uv.ckpt"
    monkeypatch.setenv("PIXEL3DMM_UV_CKPT", str(tmp_path / "env.ckpt"))
    assert loader.checkpoint_path("") == tmp_path / "env.ckpt"
    assert loader.checkpoint_path(str(tmp_path / "p.ckpt")) == tmp_path / "p.ckpt"
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "timm" else real(n, *a))
    assert loader.availability("").startswith("uv=pixel3dmm needs the timm package")


def test_the_official_package_is_imported_nowhere():
    from tests.helpers import PROJECT_ROOT

    pkg = "pixel" + "3dmm"  # not spelled out, so that this file does not match itself
    hits = [
        str(p)
        for d in ("vggtface", "plugins", "stages", "tests")
        for p in (PROJECT_ROOT / d).rglob("*.py")
        if f"import {pkg}" in p.read_text() or f"from {pkg}" in p.read_text()
    ]
    assert hits == [] and "pixel3dmm" not in sys.modules


def test_licence_strings():
    from vggtface.plugins.frames.auto import AutoFrames
    from vggtface.plugins.imports.npz_geometry import NpzGeometry
    from vggtface.plugins.imports.uv_folder import FolderUV

    assert "CC BY-NC 4.0" in Pixel3DMMUV.licence and "CelebAMask-HQ" in Pixel3DMMUV.licence
    assert NpzGeometry.licence is None and "CC BY-NC 4.0" in FolderUV.licence
    assert "Intel License" in AutoFrames.licence
