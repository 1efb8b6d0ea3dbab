"""The bench's fringe of hair over the forehead: the face masks cut, the hair as occluder masks."""

from __future__ import annotations

import json

import numpy as np

from vggtface.synth.fringe import WIDEN_PX, fringe


def _square_mask(size: int = 100) -> np.ndarray:
    mask = np.zeros((size, size), np.float32)
    mask[20:80, 30:70] = 1.0  # face rows 20-79, columns 30-69
    return mask


def test_the_fringe_cuts_the_top_of_the_face_mask_and_gives_the_hair():
    face, hair = fringe(_square_mask(), 0.25, np.random.default_rng(0))
    assert face.dtype == hair.dtype == np.float32
    # the cut lies 0.25 of the face's height (59 rows) below its top row, within the 4 px wave
    assert (face[:30] < 0.5).all() and (face[40:80, 30:70] > 0.5).all() and (face[80:] == 0).all()
    assert (hair[:30, 30 - WIDEN_PX : 70 + WIDEN_PX] == 1).all() and (hair[42:] == 0).all()
    assert (hair[:, : 30 - WIDEN_PX] == 0).all() and (hair[:, 70 + WIDEN_PX :] == 0).all()
    # hair and face meet: no row between them is neither
    assert ((face > 0.5) | (hair > 0.5))[20:80, 30:70].all()
    # a view without a face keeps its mask and has no hair
    empty, none = fringe(np.zeros((10, 10), np.float32), 0.25, np.random.default_rng(0))
    assert not empty.any() and not none.any()


def test_the_fringe_copy_of_a_capture_is_written_once_and_again_when_the_capture_changes(tmp_path):
    from vggtface.bench.synthetic import fringe_layout

    cap = tmp_path / "rig-typical-6-0"
    (cap / "mask").mkdir(parents=True)
    (cap / "uv").mkdir()
    for i in range(2):
        np.save(cap / "mask" / f"view_{i:02d}.npy", _square_mask())
        np.save(cap / "uv" / f"view_{i:02d}_uv.npy", np.zeros((4, 4, 2), np.float32))
    (cap / "capture.json").write_text(json.dumps({"magnitudes": {"a": 1}}))

    out = fringe_layout(cap, 0.25, True)
    assert out.name == "rig-typical-6-0-fringe0.25"
    assert sorted(p.name for p in (out / "occluder").iterdir()) == ["view_00.npy", "view_01.npy"]
    assert (np.load(out / "mask" / "view_00.npy")[:30] < 0.5).all()
    assert (np.load(out / "occluder" / "view_01.npy")[:30, 30:70] == 1).all()
    assert (np.load(cap / "mask" / "view_00.npy")[20:30, 30:70] == 1).all()  # the capture itself is untouched
    assert json.loads((out / "capture.json").read_text())["fringe"] == {"share": 0.25, "occluder": True}

    np.save(out / "mask" / "view_00.npy", np.ones((100, 100), np.float32))  # kept while the capture is the same
    assert fringe_layout(cap, 0.25, True) == out and np.load(out / "mask" / "view_00.npy").all()
    (cap / "capture.json").write_text(json.dumps({"magnitudes": {"a": 2}}))  # the capture was written again
    fringe_layout(cap, 0.25, True)
    assert not np.load(out / "mask" / "view_00.npy").all()

    masks_only = fringe_layout(cap, 0.25, False)
    assert masks_only.name == "rig-typical-6-0-fringe0.25-masks-only" and not (masks_only / "occluder").exists()


def test_the_bench_refuses_a_fringe_it_cannot_draw(capsys):
    from vggtface.bench.synthetic import main

    assert main(["--quick", "--fringe", "0.25"]) == 2
    assert "leave out --family classic and --quick" in capsys.readouterr().err
    assert main(["--family", "rig", "--fringe", "1.5"]) == 2
    assert "in [0, 1)" in capsys.readouterr().err
    assert main(["--family", "rig", "--fringe-masks-only"]) == 2
    assert "--fringe-masks-only needs it" in capsys.readouterr().err
