"""uv=pixel3dmm as it runs by default (mirror ensemble on, facer mask), and the facer adapter on a
parser without ``bbox_scale_factor``: the UV network from a small random checkpoint
(tests/pixel3dmm_support.py), pyfacer as a TEST DOUBLE (tests/doubles)."""

from __future__ import annotations

import numpy as np

from vggtface.plugins.pixel3dmm.plugin import Pixel3DMMUV
from vggtface.plugins.pixel3dmm.preprocess import network_input
from vggtface.stages.uv import CONTRACT

from tests.pixel3dmm_support import write_tiny_checkpoint

KEPT = [2, 6, 7, 10, 11, 12, 13]  # face, brows, nose, mouth, lips in CelebAMask-HQ order


def _facer_mask(facer, size: int) -> np.ndarray:
    """The mask the adapter must make from the double's logits: kept-class probability / its max."""
    logits = facer.analytic_logits(0.9, size, size)  # the better of the two faces
    p = np.exp(logits - logits.max(0)) / np.exp(logits - logits.max(0)).sum(0)
    kept = p[KEPT].sum(0)
    return kept / kept.max()


class _Frames:
    def __init__(self, images, sources):
        self._images = images
        self.attrs = {"sources": sources}

    def __getitem__(self, name):
        return self._images

    def shape(self, name):
        return self._images.shape


def test_run_with_defaults_averages_the_mirror_and_masks_with_facer(facer_double, tmp_path, monkeypatch):
    import torch

    from vggtface.plugins.pixel3dmm.ensemble import ensemble_uv, to_unit_range
    from vggtface.plugins.pixel3dmm.loader import load_network

    facer, det, par = facer_double
    ckpt = write_tiny_checkpoint(tmp_path / "uv.ckpt", seed=2)
    monkeypatch.setenv("PIXEL3DMM_UV_CKPT", str(ckpt))
    imgs = np.random.default_rng(5).integers(60, 256, (3, 40, 40, 3), dtype=np.uint8)
    imgs[2] = 0  # no face in view 2
    plugin = Pixel3DMMUV()
    params = plugin.Params(device="cpu", facer_detector_weights=det, facer_parser_weights=par)  # defaults otherwise
    assert params.mirror_ensemble and params.mask == "facer" and params.precision == "float32"
    frames = _Frames(imgs, ["a.png", "b.png", "c.png"])
    res = plugin.run({"frames": frames}, params)
    CONTRACT.validate(res, {"frames": frames}, "pixel3dmm")

    net = load_network(ckpt).net
    x = torch.from_numpy(network_input(imgs, 512))[:, None]
    with torch.no_grad():
        direct, mirrored = net(x), net(torch.flip(x, dims=[3]))
    np.testing.assert_allclose(res.arrays["uv"], ensemble_uv(direct, mirrored).numpy(), atol=1e-5)
    assert np.abs(res.arrays["uv"] - to_unit_range(direct).numpy()).max() > 1e-3  # the ensemble changes the answer

    mask = _facer_mask(facer, 512)
    np.testing.assert_allclose(res.arrays["mask"][0], mask, atol=1e-5)
    np.testing.assert_allclose(res.arrays["mask"][1], mask, atol=1e-5)
    np.testing.assert_array_equal(res.arrays["mask"][2], 0.0)
    occluder = res.arrays["occluder"]  # what may hide the face, for the solve's silhouette
    assert occluder.shape == (3, 512, 512) and occluder.max() > 0.1
    np.testing.assert_array_equal(occluder[2], 0.0)
    assert (
        res.attrs["mirror_ensemble"] is True and res.attrs["mask"] == "facer" and res.attrs["mask_no_face_views"] == [2]
    )
    assert facer.ParserDouble.scales == [params.facer_bbox_scale]


def test_parser_without_bbox_scale_factor_is_called_without_it(facer_double, monkeypatch):
    """Older pyfacer parsers take (images, data) only: the adapter must not pass the keyword."""
    from vggtface.masks.choose import make_masks
    from vggtface.masks.params import MaskParams

    facer, det, par = facer_double
    original = facer.ParserDouble.forward

    def forward(self, images, data):  # no bbox_scale_factor
        return original(self, images, data)

    monkeypatch.setattr(facer.ParserDouble, "forward", forward)
    imgs = np.random.default_rng(1).integers(60, 256, (2, 12, 12, 3), dtype=np.uint8)
    masks, _, attrs = make_masks(
        MaskParams(mask="facer", facer_detector_weights=det, facer_parser_weights=par, facer_bbox_scale=1.4),
        imgs,
        ["a", "b"],
        16,
        "cpu",
    )
    assert facer.ParserDouble.scales == [1.0]  # the parser's own default: the keyword was dropped
    np.testing.assert_allclose(masks, np.stack([_facer_mask(facer, 16)] * 2), atol=1e-5)
    assert attrs == {"mask": "facer", "mask_no_face_views": []}
