"""Face masks: label choice, the pyfacer adapter (against a TEST DOUBLE of pyfacer), mask files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vggtface.errors import UserError
from vggtface.masks.choose import make_masks, mask_availability, mask_resources, view_stems
from vggtface.masks.facer_parser import availability, best_face_per_image, normalise_by_max
from vggtface.masks.files import read_mask_folder
from vggtface.masks.labels import CELEBM_LABELS, OCCLUDER_LABELS, keep_indices
from vggtface.masks.params import MaskParams


def test_kept_classes_follow_celebm_label_order():
    assert [CELEBM_LABELS[i] for i in keep_indices(CELEBM_LABELS)] == [
        "face",
        "rb",
        "lb",
        "nose",
        "imouth",
        "llip",
        "ulip",
    ]
    assert keep_indices(CELEBM_LABELS) == [2, 6, 7, 10, 11, 12, 13]
    # the reference's list of dropped indices, minus glasses (15) which this toolkit drops too
    reference_bad = {0, 1, 3, 4, 5, 8, 9, 14, 16, 17, 18}
    assert set(range(19)) - set(keep_indices(CELEBM_LABELS)) == reference_bad | {15}
    with pytest.raises(ValueError):
        keep_indices(["background", "hair"])
    # what may hide or border the face: none of the face's classes, never the background or the clothes
    occluders = [CELEBM_LABELS[i] for i in keep_indices(CELEBM_LABELS, OCCLUDER_LABELS)]
    assert occluders == ["neck", "rr", "lr", "hair", "eyeg", "hat", "earr", "neck_l"]


def test_best_face_per_image_and_normalisation():
    assert best_face_per_image(np.array([0, 0, 2, 2, 2]), np.array([0.5, 0.7, 0.9, 0.95, 0.1]), 4) == [1, None, 3, None]
    m = np.array([[0.0, 0.2], [0.4, 0.5]], np.float32)
    np.testing.assert_allclose(normalise_by_max(m), m / 0.5)
    np.testing.assert_array_equal(normalise_by_max(np.zeros((2, 2))), np.zeros((2, 2)))


def test_facer_adapter_against_double(facer_double):
    facer, det, par = facer_double
    imgs = np.random.default_rng(0).integers(60, 256, (3, 12, 12, 3), dtype=np.uint8)
    imgs[1] = 0  # no face in view 1
    params = MaskParams(mask="facer", facer_detector_weights=det, facer_parser_weights=par)
    masks, occluder, attrs = make_masks(params, imgs, ["a.png", "b.png", "c.png"], 16, "cpu")
    logits = facer.analytic_logits(0.9, 16, 16)  # the better face (score 0.9) of each image
    p = np.exp(logits - logits.max(0)) / np.exp(logits - logits.max(0)).sum(0)
    want = p[[2, 6, 7, 10, 11, 12, 13]].sum(0)
    want = want / want.max()
    assert masks.shape == (3, 16, 16) and masks.dtype == np.float32
    np.testing.assert_allclose(masks[0], want, atol=1e-5)
    np.testing.assert_allclose(masks[2], want, atol=1e-5)
    np.testing.assert_array_equal(masks[1], 0)
    # the occluder: hair, hat, glasses, ears, earrings, neck and necklace, summed and not normalised
    cover = p[[14, 16, 15, 5, 4, 17, 1, 18]].sum(0)
    assert occluder.shape == (3, 16, 16) and occluder.dtype == np.float32 and 0.1 < cover.max() < 0.99
    np.testing.assert_allclose(occluder[0], cover, atol=1e-5)
    np.testing.assert_array_equal(occluder[1], 0)
    assert attrs == {"mask": "facer", "mask_no_face_views": [1]}
    assert facer.ParserDouble.scales == [1.25]  # bbox_scale_factor passed where the parser takes it


def test_facer_missing_falls_back_with_a_warning_and_a_named_file_is_an_error(tmp_path, monkeypatch):
    import importlib.util

    from vggtface.masks.choose import FALLBACK, mask_availability, mask_resources

    imgs = np.random.default_rng(0).integers(0, 255, (2, 16, 16, 3), dtype=np.uint8)
    fallback, no_occluder, _ = make_masks(MaskParams(mask=FALLBACK), imgs, [], 8, "cpu")
    assert no_occluder is None
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "facer" else real(n, *a))
    assert mask_availability(MaskParams()) is None  # the default run goes on
    masks, occluder, attrs = make_masks(MaskParams(mask="facer"), imgs, [], 8, "cpu")
    np.testing.assert_array_equal(masks, fallback)
    assert occluder is None
    assert attrs["mask"] == FALLBACK and attrs["mask_requested"] == "facer"
    (warning,) = attrs["warnings"]
    assert warning.startswith(
        f"uv.mask=facer cannot run (pyfacer is not installed), so every pixel counts as face (uv.mask={FALLBACK}): "
    )
    assert "1-4 % per-vertex and 5-7 % chamfer error" in warning and "`vggtface models download facer`" in warning
    assert mask_resources(MaskParams()) == {"mask_fallback": f"{FALLBACK} (pyfacer is not installed)"}
    assert availability().startswith("mask=facer needs the pyfacer package")  # what loading the masker itself says

    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: object() if n == "facer" else real(n, *a))
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "th"))
    hub = tmp_path / "th" / "hub" / "checkpoints"
    _, _, attrs = make_masks(MaskParams(), imgs, [], 8, "cpu")
    assert f"are not in {hub}" in attrs["warnings"][0] and attrs["mask"] == FALLBACK
    named = MaskParams(facer_detector_weights=str(tmp_path / "det.pth"))
    assert mask_availability(named) == (
        f"the face detector weights file {tmp_path / 'det.pth'} does not exist: "
        "fix uv.facer_detector_weights or leave it empty."
    )


def test_mask_none_and_files(tmp_path):
    imgs = np.zeros((2, 10, 10, 3), np.uint8)
    m, occluder, a = make_masks(MaskParams(mask="none"), imgs, [], 8, "cpu")
    assert occluder is None
    np.testing.assert_array_equal(m, np.ones((2, 8, 8), np.float32))
    assert a == {"mask": "none"}
    folder = tmp_path / "masks"
    folder.mkdir()
    np.save(folder / "b.npy", np.full((8, 8), 0.25, np.float32))
    Image.fromarray(np.full((16, 16), 255, np.uint8)).save(folder / "a.png")
    m, occluder, a = make_masks(MaskParams(mask="file", mask_path=str(folder)), imgs, ["x/a.jpg", "y/b.jpg"], 8, "cpu")
    assert occluder is None
    np.testing.assert_allclose(m[0], 1.0)
    np.testing.assert_allclose(m[1], 0.25)
    assert [Path(p).name for p in a["mask_files"]] == ["a.png", "b.npy"]
    # occluder masks beside them (mask=file only), named as the masks; their files enter the fingerprint
    hair = tmp_path / "hair"
    hair.mkdir()
    np.save(hair / "a.npy", np.full((8, 8), 0.75, np.float32))
    np.save(hair / "b.npy", np.zeros((8, 8), np.float32))
    with_hair = MaskParams(mask="file", mask_path=str(folder), occluder_path=str(hair))
    assert mask_availability(with_hair) is None and mask_resources(with_hair)["occluder_files"].startswith("sha256:")
    _, occluder, a = make_masks(with_hair, imgs, ["x/a.jpg", "y/b.jpg"], 8, "cpu")
    np.testing.assert_allclose(occluder[:, 0, 0], [0.75, 0.0])
    assert [Path(p).name for p in a["occluder_files"]] == ["a.npy", "b.npy"]
    assert mask_availability(MaskParams(mask="none", occluder_path=str(hair))) == (
        "uv.occluder_path is read with uv.mask=file only (this run has uv.mask=none): leave it empty."
    )
    missing = with_hair.model_copy(update={"occluder_path": str(tmp_path / "x")})
    assert "the occluder folder" in mask_availability(missing)
    # names that do not match: sorted order when the count fits, else an error naming the folder
    m, _ = read_mask_folder(folder, ["v0", "v1"], 8)
    np.testing.assert_allclose(m[:, 0, 0], [1.0, 0.25])
    with pytest.raises(UserError, match=r"holds 2 file\(s\).*3 views"):
        read_mask_folder(folder, ["v0", "v1", "v2"], 8)
    with pytest.raises(UserError, match="mask_path"):
        make_masks(MaskParams(mask="file"), imgs, [], 8, "cpu")
    np.save(folder / "b.npy", np.zeros((4, 6), np.float32))
    with pytest.raises(UserError, match="square"):
        read_mask_folder(folder, ["a", "b"], 8)


def test_view_stems():
    srcs = ["/p/img_01.jpg", {"video": "/v/clip.mp4", "time": 0.5, "index": 12}]
    assert view_stems(srcs, 3) == ["img_01", "clip_00012", "view_02"]


def test_ellipse_mask_formula_and_views_without_a_face():
    from vggtface.masks.ellipse import DROP, HALF_HEIGHT, HALF_WIDTH, ellipse_mask, ellipse_masks

    m = ellipse_mask((20.5, 10.0, 40.0), 100, 100)  # box x=20.5, y=10, side 40: centre (40.5, 30 + DROP * 40)
    row = int(30.0 + DROP * 40)
    assert m.dtype == np.float32 and m.max() == pytest.approx(1.0) and m.min() >= 0.0
    assert m[row, 40] > 0.99 and m[2, 2] < 1e-6
    edge = 40.5 + HALF_WIDTH * 40  # a pixel centre (index + 0.5) on the ellipse: half way down the soft edge
    assert float(edge - 0.5).is_integer() and m[row, int(edge - 0.5)] == pytest.approx(0.5, abs=0.02)
    bottom = 30.0 + DROP * 40 + HALF_HEIGHT * 40
    assert m[int(bottom) - 3, 40] > 0.9 and m[int(bottom) + 3, 40] < 0.1
    masks, found = ellipse_masks(np.full((2, 64, 64, 3), 128, np.uint8), 32)  # nothing to find: all ones
    assert found == [False, False] and masks.shape == (2, 32, 32) and np.all(masks == 1.0)


def test_ellipse_finds_the_face_of_a_real_frontal_photo(shared):
    from vggtface.masks.ellipse import ellipse_masks

    photo = np.asarray(Image.open(shared("data", "nersemble_example1", "222200037.png")).convert("RGB"))
    h, w = photo.shape[:2]
    top = (h - w) // 2
    crop = photo[top : top + w]  # the centre square, as frames.crop=center
    masks, found = ellipse_masks(crop[None], 128)
    assert found == [True]
    inside = masks[0] > 0.5
    assert 0.05 < inside.mean() < 0.6  # a face-sized ellipse, not the whole crop
    ys, xs = np.nonzero(inside)
    assert 30 < xs.mean() < 98 and 20 < ys.mean() < 108  # around the middle of the crop, where the face is
