"""Square crops: centre and face squares, borders, the crop record and mapping back to the source."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vggtface.errors import UserError
from vggtface.plugins.frames.build import build_frames
from vggtface.plugins.frames.crop import center_square, crop_to_source, cut_square, extract_crops, face_squares
from vggtface.plugins.frames.detect import FaceBox, choose_faces, temporal_check
from vggtface.plugins.frames.params import FramesParams
from vggtface.plugins.frames.readers import Frame


def test_center_square_matches_reference_offsets():
    assert center_square(550, 802) == (0, 126, 550)
    assert center_square(1080, 720) == (180, 0, 720)
    assert center_square(31, 20) == (5, 0, 20)  # floor((31-20)/2)
    assert center_square(64, 64) == (0, 0, 64)


def test_cut_square_pads_outside_with_black():
    img = np.arange(5 * 6 * 3, dtype=np.uint8).reshape(5, 6, 3) + 1
    out = cut_square(img, -2, 3, 4)
    assert out.shape == (4, 4, 3)
    np.testing.assert_array_equal(out[:2, 2:], img[3:5, 0:2])
    assert (out[:, :2] == 0).all() and (out[2:] == 0).all()
    np.testing.assert_array_equal(cut_square(img, 1, 1, 3), img[1:4, 1:4])


def test_extract_crops_common_size_and_record():
    a = np.zeros((40, 60, 3), np.uint8)
    b = np.zeros((80, 80, 3), np.uint8)
    squares = np.array([[10, 0, 40], [0, 0, 80]])
    imgs, crop = extract_crops([a, b], squares, max_size=1024)
    assert imgs.shape == (2, 80, 80, 3) and crop.dtype == np.float32  # the largest crop's size: none loses detail
    np.testing.assert_allclose(crop, [[10, 0, 40, 2.0], [0, 0, 80, 1.0]])
    imgs, crop = extract_crops([a, b], squares, max_size=64)
    assert imgs.shape == (2, 64, 64, 3)
    np.testing.assert_allclose(crop[:, 3], [64 / 40, 64 / 80])
    imgs, crop = extract_crops([a, b], squares, max_size=16)
    assert imgs.shape == (2, 16, 16, 3)
    np.testing.assert_allclose(crop[:, 3], [16 / 40, 16 / 80])


def test_crop_maps_back_to_source_pixels():
    # a bright dot at source pixel (x=37, y=21); after crop + 2x shrink it lands where crop_to_source says
    src = np.zeros((60, 80, 3), np.uint8)
    src[20:22, 36:38] = 255  # 2x2 block centred at (37, 21)
    imgs, crop = extract_crops([src], np.array([[20, 5, 40]]), max_size=20)
    img = imgs[0, ..., 0].astype(float)
    ys, xs = np.mgrid[0:20, 0:20] + 0.5
    cu, cv = (img * xs).sum() / img.sum(), (img * ys).sum() / img.sum()
    np.testing.assert_allclose(crop_to_source(np.array([cu, cv]), crop[0]), [37.0, 21.0], atol=1e-6)


def test_face_squares_common_size_shift_and_pad():
    centers = np.array([[50.0, 50.0], [10.0, 90.0], [np.nan, np.nan]])
    sizes = np.array([20.0, 30.0, np.nan])
    img = np.array([[100, 100], [100, 100], [100, 100]])
    sq, side = face_squares(centers, sizes, img, margin=0.5, shift=True)
    assert side == 50  # median(20, 30) * (1 + 2 * 0.5)
    np.testing.assert_array_equal(sq, [[25, 25, 50], [0, 50, 50], [25, 25, 50]])  # shifted inside, centred
    sq, _ = face_squares(centers, sizes, img, margin=0.5, shift=False)
    np.testing.assert_array_equal(sq[1], [-15, 65, 50])  # kept on the face, padded
    # larger than the image: centred padding even when shifting
    sq, side = face_squares(centers[:1], np.array([100.0]), img[:1], margin=0.5, shift=True)
    np.testing.assert_array_equal(sq, [[-50, -50, 200]])


def test_choose_faces_ignores_boxes_of_the_wrong_size():
    face = lambda x, s, det="frontal", rank=0: FaceBox(x, 0, s, s, det, rank)  # noqa: E731
    cands = [
        [face(0, 100)],
        [face(0, 30), face(50, 125 / 0.8, "profile", 2)],  # a small stray frontal box, the real face as profile
        [face(0, 95), face(300, 250, "frontal-alt2", 1)],
        [],
        [face(0, 10)],
    ]
    got = choose_faces(cands)
    assert got[0].size == 100 and got[1].detector == "profile" and got[1].size == pytest.approx(125)
    assert got[2].size == 95 and got[3] is None and got[4] is None


def test_choose_faces_prefers_the_box_near_the_other_faces():
    box = lambda x, y, s=100: FaceBox(x, y, s, s, "frontal", 0)  # noqa: E731
    cands = [[box(0, 0)], [box(10, 0)], [box(5, 5)], [box(300, 300, 110), box(8, 2, 98)]]
    assert choose_faces(cands)[3].x == 8  # not the larger stray box far from the others


def test_temporal_check_replaces_a_stray_face():
    box = lambda x, rank=0: FaceBox(x, 0, 100, 100, "frontal" if rank == 0 else "profile", rank)  # noqa: E731
    chosen = [box(0), box(10), box(500), box(20), box(30)]
    extra = {2: [box(500), box(15, 2)]}
    got = temporal_check(chosen, lambda i: extra.get(i, []), ref=100.0)
    assert [b.x if b else None for b in got] == [0, 10, 15, 20, 30]
    got = temporal_check(chosen, lambda i: [box(500)], ref=100.0)
    assert got[2] is None and got[0].x == 0


def _frames_with_face(monkeypatch, found: list[bool], w: int = 100, h: int = 80):
    frames = [Frame(np.full((h, w, 3), i, np.uint8), f"f{i}.png") for i in range(len(found))]
    boxes = [FaceBox(30 + i, 20, 20, 20, "frontal") if ok else None for i, ok in enumerate(found)]
    monkeypatch.setattr(
        "vggtface.plugins.frames.build.detect_faces", lambda fr: [boxes[int(f.image[0, 0, 0])] for f in fr]
    )
    return frames


def test_face_crop_drops_or_keeps_frames_without_face(monkeypatch):
    frames = _frames_with_face(monkeypatch, [True, False, True, True])
    res = build_frames(frames, FramesParams(crop="face", margin=0.5), "in")
    assert res.attrs["sources"] == ["f0.png", "f2.png", "f3.png"] and res.attrs["faces_found"] == 3
    assert res.attrs["dropped"] == [{"source": "f1.png", "reason": "no face found"}]
    np.testing.assert_allclose(res.arrays["crop"][:, :3], [[20, 10, 40], [22, 10, 40], [23, 10, 40]])
    res = build_frames(frames, FramesParams(crop="face", margin=0.5, no_face="center"), "in")
    assert len(res.attrs["sources"]) == 4 and res.attrs["faces"][1] is None
    np.testing.assert_allclose(res.arrays["crop"][1, :3], [30, 20, 40])


def test_face_crop_needs_two_faces(monkeypatch):
    frames = _frames_with_face(monkeypatch, [True, False, False])
    with pytest.raises(UserError, match="only 1 of 3 frames"):
        build_frames(frames, FramesParams(crop="face"), "in")


def test_face_crop_nersemble_finds_every_face(shared):
    folder = shared("data", "nersemble_example1")
    from vggtface.plugins.frames.auto import AutoFrames

    p = AutoFrames()
    res = p.run({}, p.Params(input=str(folder), crop="face"))
    assert res.attrs["faces_found"] == 16 and res.attrs["dropped"] == []
    crop = res.arrays["crop"]
    assert np.all(crop[:, 2] == crop[0, 2])  # one square size for the capture
    s = res.arrays["images"].shape[1]
    np.testing.assert_allclose(crop[:, 3], s / crop[:, 2])
    # each crop is the source square (scale 1 here) and contains the detected face box
    src = np.asarray(Image.open(folder / "222200038.png").convert("RGB"))
    i = [str(x).endswith("222200038.png") for x in res.attrs["sources"]].index(True)
    x0, y0, side, _ = crop[i].astype(int)
    np.testing.assert_array_equal(res.arrays["images"][i], cut_square(src, x0, y0, side)[:s, :s])
    for (bx, by, bw, bh), (cx0, cy0, cs, _) in zip([f["box"] for f in res.attrs["faces"]], crop):
        assert cx0 <= bx + bw / 2 <= cx0 + cs and cy0 <= by + bh / 2 <= cy0 + cs


def test_face_crop_video_finds_faces(shared):
    clip = shared("data", "video", "ex1.mp4")
    from vggtface.plugins.frames.auto import AutoFrames

    p = AutoFrames()
    res = p.run({}, p.Params(input=str(clip), crop="face"))
    assert res.attrs["faces_found"] == 16
    assert res.arrays["images"].shape[0] == 16
    assert np.all(res.arrays["crop"][:, 2] == res.arrays["crop"][0, 2])
