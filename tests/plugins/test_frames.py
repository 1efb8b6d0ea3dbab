"""frames plugins: photos, video, auto, input identity (crops geometry: test_frames_crop.py); through
the CLI, more than 16 photos and HEIC photos."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests import toy_plugins as toy
from vggtface.artifacts import Workspace
from vggtface.cli import main
from vggtface.errors import UserError
from vggtface.plugins.frames.auto import AutoFrames
from vggtface.plugins.frames.images import ImageFrames
from vggtface.plugins.frames.readers import read_photo, spread_indices, window_middles
from vggtface.plugins.frames.video import VideoFrames
from vggtface.stages.frames import CONTRACT


def _rgb(seed: int, h: int, w: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _synthetic_capture(folder: Path, views: int = 4, size: int = 64) -> list[np.ndarray]:
    """A folder like `vggtface synth OUT`: view_00.png ... plus synthetic.npz."""
    folder.mkdir(parents=True, exist_ok=True)
    imgs = [_rgb(i, size, size) for i in range(views)]
    for i, im in enumerate(imgs):
        Image.fromarray(im).save(folder / f"view_{i:02d}.png")
    np.savez(folder / "synthetic.npz", vertices=np.zeros((3, 3)))
    return imgs


def test_auto_on_synthetic_capture_is_identity(tmp_path):
    imgs = _synthetic_capture(tmp_path / "cap")
    plugin = AutoFrames()
    res = plugin.run({}, plugin.Params(input=str(tmp_path / "cap")))
    CONTRACT.validate(res, {}, "auto")
    np.testing.assert_array_equal(res.arrays["images"], np.stack(imgs))
    np.testing.assert_array_equal(res.arrays["crop"], np.tile([[0, 0, 64, 1]], (4, 1)).astype(np.float32))
    assert res.arrays["crop"].dtype == np.float32
    assert res.attrs["sources"] == [str(tmp_path / "cap" / f"view_{i:02d}.png") for i in range(4)]
    assert res.attrs["input"] == str(tmp_path / "cap") and res.attrs["input_kind"] == "images"


def test_identity_is_the_photos_the_stage_reads(tmp_path):
    """The photos' names and bytes key the input; sidecars, junk, hidden files and times do not."""
    import os

    _synthetic_capture(tmp_path / "cap")
    plugin = AutoFrames()
    params = plugin.Params(input=str(tmp_path / "cap"))
    first = plugin.resources(params)
    assert first["input"].startswith("photos:") and plugin.resources(params) == first
    np.savez(tmp_path / "cap" / "synthetic.npz", vertices=np.ones((3, 3)))  # read by the oracle, which keys it itself
    (tmp_path / "cap" / ".DS_Store").write_bytes(b"Bud1")
    (tmp_path / "cap" / "._view_01.png").write_bytes(b"\x00\x05\x16\x07")
    (tmp_path / "cap" / "Thumbs.db").write_bytes(b"\xd0\xcf")
    (tmp_path / "cap" / "notes.txt").write_text("x")
    (tmp_path / "cap" / "ws").mkdir()
    os.utime(tmp_path / "cap" / "view_00.png", ns=(10**9, 10**9))
    assert plugin.resources(params) == first
    assert [Path(s).name for s in plugin.run({}, params).attrs["sources"]] == [f"view_{i:02d}.png" for i in range(4)]
    Image.fromarray(_rgb(99, 64, 64)).save(tmp_path / "cap" / "view_01.png")
    second = plugin.resources(params)
    assert second != first
    (tmp_path / "cap" / "view_01.png").rename(tmp_path / "cap" / "view_09.png")  # a name is part of it
    assert plugin.resources(params) not in (first, second)


def test_identity_reads_only_the_selected_photos(tmp_path):
    for i in range(5):
        Image.fromarray(_rgb(i, 8, 8)).save(tmp_path / f"v{i}.png")
    p = ImageFrames()
    three = p.Params(input=str(tmp_path), views=3)  # v0, v2, v4
    first = p.resources(three)
    Image.fromarray(_rgb(50, 8, 8)).save(tmp_path / "v1.png")  # not selected: not read, not keyed
    assert p.resources(three) == first
    assert p.resources(p.Params(input=str(tmp_path), views=0)) != first
    Image.fromarray(_rgb(51, 8, 8)).save(tmp_path / "v2.png")
    assert p.resources(three) != first


def test_the_oracle_keys_the_capture_it_reads(tmp_path):
    from vggtface.plugins.synthetic.oracle import OracleGeometry

    _synthetic_capture(tmp_path / "cap")
    frames = AutoFrames()
    others = {"frames": (frames, frames.Params(input=str(tmp_path / "cap")))}
    oracle = OracleGeometry()
    first = oracle.resources_in(oracle.Params(), others)
    assert first["capture"].startswith("sha256:")
    assert oracle.resources_in(oracle.Params(capture=str(tmp_path / "cap")), {}) == first  # the same file, named
    np.savez(tmp_path / "cap" / "synthetic.npz", vertices=np.ones((3, 3)))
    assert oracle.resources_in(oracle.Params(), others) != first


def test_natural_sort_and_view_selection(tmp_path):
    for i in (1, 2, 10, 3, 20):
        Image.fromarray(np.full((8, 8, 3), i, np.uint8)).save(tmp_path / f"v{i}.png")
    p = ImageFrames()
    res = p.run({}, p.Params(input=str(tmp_path), views=3))
    assert [Path(s).name for s in res.attrs["sources"]] == ["v1.png", "v3.png", "v20.png"]
    assert res.arrays["images"][:, 0, 0, 0].tolist() == [1, 3, 20]
    assert res.attrs["photos_total"] == 5
    res = p.run({}, p.Params(input=str(tmp_path), views=0))
    assert res.arrays["images"][:, 0, 0, 0].tolist() == [1, 2, 3, 10, 20]
    assert spread_indices(16, 16) == list(range(16)) and spread_indices(5, 3) == [0, 2, 4]


def test_list_file_and_list_input(tmp_path):
    for n in "abc":
        Image.fromarray(_rgb(ord(n), 10, 10)).save(tmp_path / f"{n}.png")
    (tmp_path / "pick.txt").write_text("# chosen\nc.png\n\na.png\n")
    p = AutoFrames()
    res = p.run({}, p.Params(input=str(tmp_path / "pick.txt")))
    assert [Path(s).name for s in res.attrs["sources"]] == ["c.png", "a.png"]
    res = p.run({}, p.Params(input=[str(tmp_path / "b.png"), str(tmp_path / "a.png")]))
    assert [Path(s).name for s in res.attrs["sources"]] == ["b.png", "a.png"]


def test_exif_orientation_and_modes(tmp_path):
    base = np.zeros((20, 30, 3), np.uint8)  # H=20, W=30
    base[:10, :15] = (250, 30, 30)  # red block top-left
    base[10:, 15:] = (30, 30, 250)  # blue block bottom-right
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 clockwise for display
    Image.fromarray(base).save(tmp_path / "rot.jpg", exif=exif.tobytes(), quality=100)
    shown = read_photo(tmp_path / "rot.jpg")
    assert shown.shape == (30, 20, 3)
    want = np.rot90(base, -1).astype(float)
    for ys, xs in ((slice(3, 7), slice(13, 17)), (slice(23, 27), slice(3, 7)), (slice(3, 7), slice(3, 7))):
        np.testing.assert_allclose(shown[ys, xs].mean(axis=(0, 1)), want[ys, xs].mean(axis=(0, 1)), atol=25)
    gray = np.arange(64, dtype=np.uint8).reshape(8, 8) * 4
    Image.fromarray(gray, "L").save(tmp_path / "g.png")
    np.testing.assert_array_equal(read_photo(tmp_path / "g.png"), np.repeat(gray[..., None], 3, 2))
    rgba = np.dstack([_rgb(2, 8, 8), np.full((8, 8), 7, np.uint8)])
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    np.testing.assert_array_equal(read_photo(tmp_path / "a.png"), rgba[..., :3])
    deep = (np.arange(64, dtype=np.uint16).reshape(8, 8) * 1000).astype(np.uint16)
    Image.fromarray(deep).save(tmp_path / "d.png")
    np.testing.assert_array_equal(read_photo(tmp_path / "d.png")[..., 0], np.round(deep / 257.0).astype(np.uint8))
    Image.fromarray(_rgb(3, 8, 8)).save(tmp_path / "w.webp", lossless=True)
    np.testing.assert_array_equal(read_photo(tmp_path / "w.webp"), _rgb(3, 8, 8))


def test_unreadable_photo_is_named_or_skipped(tmp_path):
    for i in range(3):
        Image.fromarray(_rgb(i, 12, 12)).save(tmp_path / f"ok{i}.png")
    (tmp_path / "broken.jpg").write_bytes(b"not a jpeg")
    p = ImageFrames()
    with pytest.raises(UserError, match=r"broken\.jpg.*frames\.skip_bad=true"):
        p.run({}, p.Params(input=str(tmp_path)))
    res = p.run({}, p.Params(input=str(tmp_path), skip_bad=True))
    assert res.arrays["images"].shape[0] == 3
    assert [Path(d["source"]).name for d in res.attrs["dropped"]] == ["broken.jpg"]
    assert res.attrs["dropped"][0]["reason"].startswith("unreadable")


def test_input_errors(tmp_path):
    p = AutoFrames()
    with pytest.raises(UserError, match="frames.input is empty"):
        p.run({}, p.Params())
    with pytest.raises(UserError, match="does not exist"):
        p.run({}, p.Params(input=str(tmp_path / "nope")))
    Image.fromarray(_rgb(0, 8, 8)).save(tmp_path / "one.png")
    with pytest.raises(UserError, match="at least 2"):
        p.run({}, p.Params(input=str(tmp_path)))
    (tmp_path / "x.doc").write_text("")
    with pytest.raises(UserError, match="neither a photo"):
        p.run({}, p.Params(input=str(tmp_path / "x.doc")))


def _write_video(path: Path, frames: list[np.ndarray], rotation: int = 0, fps: int = 10) -> None:
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height = frames[0].shape[1], frames[0].shape[0]
        stream.pix_fmt = "yuv444p"
        stream.options = {"crf": "0", "preset": "ultrafast"}
        if rotation:
            stream.set_display_rotation(rotation)
        for f in frames:
            for pkt in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(pkt)
        for pkt in stream.encode():
            out.mux(pkt)


def _level_frames(n: int, h: int = 32, w: int = 48) -> list[np.ndarray]:
    return [np.full((h, w, 3), 10 * i + 5, np.uint8) for i in range(n)]


def test_video_uniform_sampling(tmp_path):
    _write_video(tmp_path / "clip.mp4", _level_frames(20))
    p = VideoFrames()
    res = p.run({}, p.Params(input=str(tmp_path / "clip.mp4"), views=4))
    CONTRACT.validate(res, {}, "video")
    idx = [s["index"] for s in res.attrs["sources"]]
    assert idx == window_middles(20, 4) == [2, 7, 12, 17]
    assert [s["time"] for s in res.attrs["sources"]] == pytest.approx([0.2, 0.7, 1.2, 1.7], abs=1e-6)
    levels = res.arrays["images"].reshape(4, -1).mean(axis=1)
    np.testing.assert_allclose(levels, [10 * i + 5 for i in idx], atol=2)
    assert res.arrays["images"].shape == (4, 32, 32, 3)
    np.testing.assert_array_equal(res.arrays["crop"], np.tile([[8, 0, 32, 1]], (4, 1)).astype(np.float32))
    assert res.attrs["video_frames"] == 20
    assert p.resources(p.Params(input=str(tmp_path / "clip.mp4")))["input"].startswith("sha256:")
    auto = AutoFrames()
    assert auto.run({}, auto.Params(input=str(tmp_path / "clip.mp4"), views=4)).attrs["input_kind"] == "video"


def test_video_sharpest_in_window(tmp_path):
    rng = np.random.default_rng(0)
    frames = []
    for i in range(12):
        sharp = i in (1, 5, 10)  # one per window of 4
        f = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) if sharp else np.full((32, 32, 3), 128, np.uint8)
        frames.append(f)
    _write_video(tmp_path / "s.mp4", frames)
    p = VideoFrames()
    res = p.run({}, p.Params(input=str(tmp_path / "s.mp4"), views=3, sharpest=True))
    assert [s["index"] for s in res.attrs["sources"]] == [1, 5, 10]
    assert res.attrs["sampling"] == "sharpest-in-window"
    plain = p.run({}, p.Params(input=str(tmp_path / "s.mp4"), views=3))
    assert [s["index"] for s in plain.attrs["sources"]] == [2, 6, 10]


def test_video_rotation_metadata(tmp_path):
    frames = [np.zeros((16, 32, 3), np.uint8) for _ in range(4)]
    for f in frames:
        f[:4, :8] = 255  # bright block top-left
    _write_video(tmp_path / "r.mp4", frames, rotation=90)
    from vggtface.plugins.frames.readers import sample_video

    got, _ = sample_video(tmp_path / "r.mp4", 2, False)
    img = got[0].image
    assert img.shape == (32, 16, 3)  # portrait after the display rotation
    # 90 degrees counter-clockwise: the top-left block goes to the bottom-left
    assert img[-4:, :4].mean() > 200 and img[:4, :4].mean() < 50


def test_nersemble_photos_center(shared):
    folder = shared("data", "nersemble_example1")
    p = AutoFrames()
    res = p.run({}, p.Params(input=str(folder)))
    assert res.arrays["images"].shape == (16, 550, 550, 3)
    np.testing.assert_array_equal(res.arrays["crop"][0], np.array([0, 126, 550, 1], np.float32))
    src = np.asarray(Image.open(folder / "220700191.png").convert("RGB"))
    np.testing.assert_array_equal(res.arrays["images"][0], src[126:676])


def test_video_clip_sixteen_frames(shared):
    clip = shared("data", "video", "ex1.mp4")
    p = AutoFrames()
    res = p.run({}, p.Params(input=str(clip)))
    assert res.arrays["images"].shape == (16, 720, 720, 3)
    assert [s["index"] for s in res.attrs["sources"]] == list(range(4, 128, 8))
    assert res.attrs["video_frames"] == 128


def test_short_video_gives_all_frames_and_images_refuse_videos(tmp_path):
    _write_video(tmp_path / "short.mp4", _level_frames(3))
    p = VideoFrames()
    res = p.run({}, p.Params(input=str(tmp_path / "short.mp4")))
    assert [s["index"] for s in res.attrs["sources"]] == [0, 1, 2]
    with pytest.raises(UserError, match="is a video: use frames=auto or frames=video"):
        ImageFrames().run({}, ImageFrames.Params(input=str(tmp_path / "short.mp4")))


def _photos(folder, n, ext=".png"):
    from PIL import Image

    folder.mkdir()
    for i in range(n):
        Image.fromarray(np.full((24, 24, 3), 10 * i, np.uint8)).save(folder / f"p_{i:02d}{ext}")


def test_more_than_16_photos_says_what_was_kept(capsys, tmp_path):
    toy.register_all()
    _photos(tmp_path / "photos", 20)
    capsys.readouterr()
    ws = tmp_path / "ws"
    args = ["run", str(tmp_path / "photos"), "-w", str(ws), "--set", "template=toy", "--set", "frames=images"]
    assert main([*args, "--until", "frames"]) == 0
    err = capsys.readouterr().err
    assert "keeps 16 of 20 photos" in err and "frames.views=0" in err, err
    frames = Workspace(ws).current("frames")
    assert frames.shape("images")[0] == 16
    dropped = frames.attrs["dropped"]
    assert len(dropped) == 4 and all(d["reason"].startswith("not selected") for d in dropped)


def test_heic_photos_are_read(tmp_path):
    toy.register_all()
    import pillow_heif  # a required dependency; the writer below needs its opener registered

    pillow_heif.register_heif_opener()
    _photos(tmp_path / "photos", 3, ".heic")
    ws = tmp_path / "ws"
    assert (
        main(
            [
                "run",
                str(tmp_path / "photos"),
                "-w",
                str(ws),
                "--set",
                "template=toy",
                "--set",
                "frames=images",
                "--until",
                "frames",
            ]
        )
        == 0
    )
    images = Workspace(ws).current("frames")["images"]
    assert images.shape[0] == 3
    np.testing.assert_allclose(images.reshape(3, -1).mean(1), [0, 10, 20], atol=2)
