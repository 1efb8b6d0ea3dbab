"""uv=pixel3dmm adapter, run against a TEST DOUBLE of the pixel3dmm package (tests/doubles)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from vggtface.errors import UserError
from vggtface.plugins.pixel3dmm.ensemble import MIRROR_U_OFFSET, predict_uv
from vggtface.plugins.pixel3dmm.plugin import Pixel3DMMUV
from vggtface.plugins.pixel3dmm.preprocess import network_input
from vggtface.stages.uv import CONTRACT

DOUBLES = Path(__file__).resolve().parents[1] / "doubles"


def _purge(prefix: str) -> None:
    for name in [m for m in sys.modules if m == prefix or m.startswith(prefix + ".")]:
        del sys.modules[name]


@pytest.fixture
def p3dmm_double(monkeypatch):
    """The pixel3dmm package double on sys.path; yields its p3dmm_system module."""
    import importlib

    monkeypatch.syspath_prepend(str(DOUBLES / "pixel3dmm_package_double"))
    _purge("pixel3dmm")
    mod = importlib.import_module("pixel3dmm.lightning.p3dmm_system")
    mod.AnalyticUVNetworkDouble.calls.clear()
    yield mod
    _purge("pixel3dmm")


def _reference_ensemble(f, x: np.ndarray) -> np.ndarray:
    """The official mirror ensemble written out in numpy for a per-image function f([V,H,W,3]) -> [V,H,W,2]."""
    direct = f(x)
    back = f(x[:, :, ::-1])[:, :, ::-1].copy()
    back[..., 0] = -back[..., 0] + 2 * 0.0075
    return np.clip(((direct + back) / 2 + 1) / 2, 0, 1)


def _images(v: int = 3, s: int = 16, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).random((v, s, s, 3)).astype(np.float32)


def test_mirror_ensemble_exact(p3dmm_double):
    import torch

    net = p3dmm_double.system({}).net
    with torch.no_grad():
        net.gain.fill_(1.7)
        net.offset.fill_(0.05)
    x = _images()
    got = predict_uv(net, x, batch_size=2)
    f = lambda im: p3dmm_double.analytic_uv(im, 1.7, 0.05)  # noqa: E731
    np.testing.assert_allclose(got, _reference_ensemble(f, x), atol=1e-6)
    # closed form for this double: the colour terms cancel in u, the column term doubles
    c = (np.arange(16) + 0.5) / 16
    u = (0.3 * (2 * c - 1) + MIRROR_U_OFFSET) / 2
    np.testing.assert_allclose(got[..., 0], np.broadcast_to((u + 1) / 2, (3, 16, 16)), atol=1e-6)
    np.testing.assert_allclose(got[..., 1], np.clip((x[..., 2] - 0.25 + 0.05 + 1) / 2, 0, 1), atol=1e-6)
    assert got.shape == (3, 16, 16, 2) and got.dtype == np.float32
    # batching: views along the batch axis, one view per sample, direct + mirrored in one call
    assert p3dmm_double.AnalyticUVNetworkDouble.calls == [(4, 1, 16, 16, 3), (2, 1, 16, 16, 3)]


def test_without_ensemble_and_clamp(p3dmm_double):
    import torch

    net = p3dmm_double.system({}).net
    with torch.no_grad():
        net.offset.fill_(0.9)  # v beyond 1 -> clamped
    x = _images(2, 8, 1)
    got = predict_uv(net, x, mirror=False)
    want = np.clip((p3dmm_double.analytic_uv(x, 1.0, 0.9) + 1) / 2, 0, 1)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert got.max() == 1.0 and (got[..., 1] == 1.0).any()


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


class _Frames:
    def __init__(self, images, sources):
        self._images = images
        self.attrs = {"sources": sources}

    def __getitem__(self, k):
        return self._images

    def shape(self, k):
        return self._images.shape


def test_plugin_run_loads_checkpoint(p3dmm_double, tmp_path, monkeypatch):
    import torch

    ckpt = tmp_path / "pretrained_weights" / "uv.ckpt"
    ckpt.parent.mkdir()
    torch.save({"hyper_parameters": {"cfg": {"model": "double"}},
                "state_dict": {"net.gain": torch.tensor([2.0]), "net.offset": torch.tensor([-0.1])}}, ckpt)
    monkeypatch.setenv("PIXEL3DMM_UV_CKPT", str(ckpt))
    imgs = np.random.default_rng(3).integers(0, 256, (2, 40, 40, 3), dtype=np.uint8)
    plugin = Pixel3DMMUV()
    params = plugin.Params(mask="none", device="cpu", mirror_ensemble=False)
    assert plugin.availability(params) is None
    assert plugin.resources(params)["checkpoint"].startswith("size:")
    frames = _Frames(imgs, ["a.png", "b.png"])
    res = plugin.run({"frames": frames}, params)
    CONTRACT.validate(res, {"frames": frames}, "pixel3dmm")
    x = network_input(imgs, 512)
    np.testing.assert_allclose(res.arrays["uv"], np.clip((p3dmm_double.analytic_uv(x, 2.0, -0.1) + 1) / 2, 0, 1), atol=1e-6)
    assert res.arrays["uv"].shape == (2, 512, 512, 2)
    np.testing.assert_array_equal(res.arrays["mask"], np.ones((2, 512, 512), np.float32))
    assert res.attrs["checkpoint"] == str(ckpt) and res.attrs["mask"] == "none"


def test_checkpoint_that_needs_pickle_is_refused(p3dmm_double, tmp_path):
    import torch

    from fractions import Fraction  # not an allowed global for weights_only loading

    ckpt = tmp_path / "uv.ckpt"
    torch.save({"hyper_parameters": {"cfg": Fraction(1, 3)}, "state_dict": {}}, ckpt)
    from vggtface.plugins.pixel3dmm.loader import load_network

    with pytest.raises(UserError, match="uv.trust_checkpoint=true"):
        load_network(ckpt, "cpu", trust=False)


def test_missing_package_and_checkpoint_messages(tmp_path, monkeypatch):
    import importlib.util

    from vggtface.plugins.pixel3dmm import loader

    monkeypatch.delenv("PIXEL3DMM_UV_CKPT", raising=False)
    monkeypatch.delenv("PIXEL3DMM_CODE_BASE", raising=False)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "pixel3dmm" else real(n, *a))
    msg = loader.availability("")
    assert msg.startswith("uv=pixel3dmm needs the Pixel3DMM package") and "pip install -e ." in msg
    assert "PIXEL3DMM_UV_CKPT" in msg and msg.count(". ") == 0 and msg.endswith(".")
    with pytest.raises(UserError, match="needs the Pixel3DMM package"):
        Pixel3DMMUV().run({"frames": _Frames(np.zeros((2, 8, 8, 3), np.uint8), [])}, Pixel3DMMUV.Params(mask="none"))
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: object() if n == "pixel3dmm" else real(n, *a))
    assert loader.checkpoint_path("") == loader.cache_checkpoint()
    assert loader.availability("") is None  # the runner fetches it (or says why not)
    assert f"checkpoint {tmp_path / 'x.ckpt'} does not exist" in loader.availability(str(tmp_path / "x.ckpt"))
    monkeypatch.setenv("PIXEL3DMM_CODE_BASE", str(tmp_path))
    assert loader.checkpoint_path("") == tmp_path / "pretrained_weights" / "uv.ckpt"
    monkeypatch.setenv("PIXEL3DMM_UV_CKPT", str(tmp_path / "env.ckpt"))
    assert loader.checkpoint_path("") == tmp_path / "env.ckpt"
    assert loader.checkpoint_path(str(tmp_path / "p.ckpt")) == tmp_path / "p.ckpt"


def test_licence_strings():
    from vggtface.plugins.imports.npz_geometry import NpzGeometry
    from vggtface.plugins.imports.uv_folder import FolderUV

    assert "CC BY-NC 4.0" in Pixel3DMMUV.licence and "CelebAMask-HQ" in Pixel3DMMUV.licence
    assert NpzGeometry.licence is None and "CC BY-NC 4.0" in FolderUV.licence
    from vggtface.plugins.frames.auto import AutoFrames

    assert "Intel License" in AutoFrames.licence


def test_trusted_checkpoint_without_matching_weights_is_refused(p3dmm_double, tmp_path):
    import torch
    from fractions import Fraction

    from vggtface.plugins.pixel3dmm.loader import load_network

    ckpt = tmp_path / "uv.ckpt"
    torch.save({"hyper_parameters": {"cfg": Fraction(1, 3)}, "state_dict": {"other.weight": torch.ones(1)}}, ckpt)
    with pytest.raises(UserError, match="None of the weights"):
        load_network(ckpt, "cpu", trust=True)
    torch.save({"hyper_parameters": {"cfg": Fraction(1, 3)}, "state_dict": {"net.gain": torch.tensor([3.0])}}, ckpt)
    net = load_network(ckpt, "cpu", trust=True)
    assert float(net.gain.detach()) == 3.0 and not net.training
