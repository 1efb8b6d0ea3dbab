"""Faults a user meets at the command line around inputs, eval, imports and batch: each case
runs the installed ``vggtface`` entry point in a subprocess, on one 8-view synthetic capture
(``vggtface synth CAP --views 8``, run with the oracle backbone and UV)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.conftest import shared_root

VGGTFACE = Path(sys.executable).with_name("vggtface")
ORACLE = ["--set", "geometry=oracle", "--set", "uv=oracle"]
FRAMES_ONLY = ["--until", "frames", "--set", "template=procedural"]  # the template stage comes first


def cli(*args: str, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """The installed console script, as a user runs it (no terminal: plain output)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    return subprocess.run([str(VGGTFACE), *map(str, args)], capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=cwd)


def refused(proc: subprocess.CompletedProcess, *words: str) -> str:
    """The one-sentence error of an exit 2, with each of ``words`` in it."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    errors = [line for line in proc.stderr.splitlines() if line.startswith("Error: ")]
    assert "Traceback" not in proc.stderr and len(errors) == 1, proc.stderr
    for w in words:
        assert w in proc.stderr, (w, proc.stderr)
    return proc.stderr


def stages(proc: subprocess.CompletedProcess) -> dict[str, tuple[str, str]]:
    """stage -> (status 'ran'/'cached', fingerprint) from the lines `vggtface run` prints."""
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-2000:])
    out = {}
    for line in proc.stdout.splitlines():
        m = re.match(r"^  (\w+)\s+(\S+)\s+(cached|[\d.]+ s)\s+([0-9a-f]{16})$", line)
        if m:
            out[m.group(1)] = ("cached" if m.group(3) == "cached" else "ran", m.group(4))
    return out


@pytest.fixture(scope="module")
def cap(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("faults") / "cap"
    proc = cli("synth", folder, "--views", "8")
    assert proc.returncode == 0, proc.stderr
    return folder


LONG_NAME = "a-rather-long-capture-name-01"


@pytest.fixture(scope="module")
def batched(cap, tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """The README's batch example on the capture, to the mesh stage: a manifest saved with a
    byte-order mark, naming the capture twice."""
    base = tmp_path_factory.mktemp("batch")
    manifest = base / "study.csv"
    manifest.write_text(f"input,name\n{cap},{LONG_NAME}\n{cap},again\n", encoding="utf-8-sig")
    root = base / "root"
    return cli("batch", manifest, "-w", root, *ORACLE, "--until", "mesh", "--workers", "cpu=1", timeout=300), root


@pytest.fixture(scope="module")
def meshed(batched) -> Path:
    """A workspace of the capture run to the mesh stage (the batch's, which equals `vggtface run`'s)."""
    proc, root = batched
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    return root / LONG_NAME


def _copy(cap: Path, dest: Path) -> Path:
    shutil.copytree(cap, dest)
    return dest


# eval --------------------------------------------------------------------------------------


def _store_mesh(ws: Path) -> Path:
    current = json.loads((ws / "mesh" / "current.json").read_text())["fingerprint"]
    return ws / "mesh" / f"{current}.zarr" / "files" / "mesh.ply"


def test_eval_against_a_scan_of_another_topology_matches_the_copied_out_mesh(cap, meshed, tmp_path):
    import trimesh

    from vggtface.synth import load_capture
    from vggtface.plugins.template.subdivide import subdivide

    capture = load_capture(cap, images=False)
    v, f, _, _ = subdivide(np.asarray(capture.vertices_gt, np.float64), np.asarray(capture.faces, np.int64), (), 1)
    order = np.random.default_rng(3).permutation(len(v))  # a scan: other vertices, in another order
    inverse = np.argsort(order)
    trimesh.Trimesh(v[order], inverse[f], process=False).export(tmp_path / "scan.ply")
    inside = _store_mesh(meshed)
    outside = tmp_path / "copied.ply"
    shutil.copyfile(inside, outside)
    a, b = tmp_path / "in.json", tmp_path / "out.json"
    assert cli("eval", inside, "--gt", tmp_path / "scan.ply", "--json", a, "--samples", 3000).returncode == 0
    assert cli("eval", outside, "--gt", tmp_path / "scan.ply", "--json", b, "--samples", 3000).returncode == 0
    ia, ib = json.loads(a.read_text()), json.loads(b.read_text())
    assert ia["correspondence"] == ib["correspondence"] == "icp" and "per_vertex_mean_mm" not in ia
    assert ia["chamfer_mean_mm"] == pytest.approx(ib["chamfer_mean_mm"], rel=1e-9)
    assert ia["chamfer_mean_mm"] < 2.0 and ia["scale"] == pytest.approx(1.0, abs=0.05)  # not 39 mm at scale 0.02
    # the capture's own ground truth (the template's vertices, moved): the store's kept pairs them
    c = tmp_path / "kept.json"
    assert cli("eval", inside, "--gt", cap / "ground_truth.ply", "--json", c, "--samples", 3000).returncode == 0
    kept = json.loads(c.read_text())
    assert kept["correspondence"] == "kept" and kept["per_vertex_mean_mm"] < 2.0


def test_eval_against_the_flame_head_pairs_no_vertices(meshed, tmp_path):
    head = shared_root() / "data" / "pixel3dmm" / "head_template.obj"
    if not head.is_file():
        pytest.skip(f"shared development data not found: {head} (set VGGTFACE_SHARED)")
    out = tmp_path / "head.json"
    proc = cli("eval", _store_mesh(meshed), "--gt", head, "--json", out, "--samples", 3000)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    assert res["n_gt_vertices"] == 5023  # the OBJ's vertices, in their order (5118 split at the UV seams)
    assert res["correspondence"] == "icp" and res["n_matched"] == 0
    assert not any(k.startswith("per_vertex") for k in res)


def test_eval_refuses_non_finite_vertices_and_a_folder(meshed, tmp_path):
    import trimesh

    mesh = trimesh.load(_store_mesh(meshed), process=False)
    v = np.array(mesh.vertices)
    v[7] = np.nan
    trimesh.Trimesh(v, mesh.faces, process=False).export(tmp_path / "nan.ply")
    refused(cli("eval", _store_mesh(meshed), "--gt", tmp_path / "nan.ply"), str(tmp_path / "nan.ply"), "non-finite")
    refused(cli("eval", _store_mesh(meshed), "--gt", tmp_path), "is a folder")


# what keys the input -----------------------------------------------------------------------


def test_unrelated_files_and_an_inner_workspace_keep_the_frames_cached(cap, tmp_path):
    folder = _copy(cap, tmp_path / "cap")
    ws = folder / "ws"  # the workspace inside the input folder
    first = stages(cli("run", folder, "-w", ws, *FRAMES_ONLY))
    assert first["frames"][0] == "ran"
    (folder / ".DS_Store").write_bytes(b"\x00\x00\x00\x01Bud1" * 10)
    (folder / "notes.txt").write_text("lighting was bad\n")
    (folder / "Thumbs.db").write_bytes(b"\xd0\xcf\x11\xe0")
    (folder / "._view_00.png").write_bytes(b"\x00\x05\x16\x07")  # macOS AppleDouble: hidden, not a photo
    os.utime(folder / "view_00.png", ns=(10**9, 10**9))  # OS metadata: times
    again = stages(cli("run", folder, "-w", ws, *FRAMES_ONLY))
    assert again["frames"] == ("cached", first["frames"][1])
    same = stages(cli("run", folder, "-w", folder, *FRAMES_ONLY))  # -w equal to the input folder
    assert same["frames"][1] == first["frames"][1]
    assert stages(cli("run", folder, "-w", folder, *FRAMES_ONLY))["frames"] == ("cached", first["frames"][1])


def test_a_photo_edited_in_place_with_size_and_mtime_restored_is_read_again(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (64, 80, 3), dtype=np.uint8)).save(folder / f"p{i}.bmp")
    ws = tmp_path / "ws"
    first = stages(cli("run", folder, "-w", ws, *FRAMES_ONLY))
    photo = folder / "p1.bmp"
    st = photo.stat()
    data = bytearray(photo.read_bytes())
    data[-10] ^= 0xFF  # one pixel byte (BMP: raw pixels), same size
    time.sleep(0.05)
    photo.write_bytes(bytes(data))
    os.utime(photo, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert photo.stat().st_size == st.st_size and photo.stat().st_mtime_ns == st.st_mtime_ns
    again = stages(cli("run", folder, "-w", ws, *FRAMES_ONLY))
    assert again["frames"][0] == "ran" and again["frames"][1] != first["frames"][1]


# frames: mixed sizes, a video beside photos, more views than frames ------------------------


def _frames_images(ws: Path) -> np.ndarray:
    from vggtface.artifacts import Workspace

    return np.asarray(Workspace(str(ws)).current("frames")["images"])


def test_photos_of_mixed_sizes_are_stored_at_the_large_ones_size_with_a_warning(tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for i, side in enumerate((600, 600, 600, 70)):
        Image.fromarray(rng.integers(0, 255, (side, side, 3), dtype=np.uint8)).save(folder / f"p{i}.png")
    proc = cli("run", folder, "-w", tmp_path / "ws", *FRAMES_ONLY, "--set", "frames.max_size=512")
    stages(proc)
    assert _frames_images(tmp_path / "ws").shape == (4, 512, 512, 3)  # max_size caps 600; not the 70 px photo's size
    assert "Warning: frames: 1 of 4 crops are enlarged more than 2x to the common 512 px" in proc.stderr
    assert "p3.png, a 70 px crop, 7.3x" in proc.stderr


def _tiny_video(path: Path, frames: int) -> Path:
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(frames):
            img = np.full((48, 64, 3), 20 * i % 255, dtype=np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def test_a_video_beside_photos_is_named_and_more_views_than_frames_get_a_note(cap, tmp_path):
    folder = tmp_path / "both"
    folder.mkdir()
    for name in ("view_00.png", "view_01.png", "view_02.png"):
        shutil.copyfile(cap / name, folder / name)
    _tiny_video(folder / "clip.mp4", 6)
    proc = cli("run", folder, "-w", tmp_path / "ws1", *FRAMES_ONLY)
    stages(proc)
    assert "holds photos and 1 video(s) (clip.mp4): the 3 photos are used and the video is not" in proc.stderr
    assert _frames_images(tmp_path / "ws1").shape[0] == 3
    video = tmp_path / "clip.mp4"
    shutil.move(folder / "clip.mp4", video)
    proc = cli("run", video, "-w", tmp_path / "ws2", *FRAMES_ONLY, "--set", "frames.views=1000")
    stages(proc)
    assert "frames.views=1000 asks for more frames than the video clip.mp4 holds: all its 6 frames are used" in (
        proc.stderr)
    assert _frames_images(tmp_path / "ws2").shape[0] == 6


# imports and synth -------------------------------------------------------------------------


def _geometry_npz(cap: Path, path: Path, **change) -> Path:
    from vggtface.synth import geometry_observation, load_capture

    geo = geometry_observation(load_capture(cap, images=False), "none", 0)
    arrays = {k: geo[k] for k in ("depth", "extrinsic", "intrinsic")}
    arrays.update(change)
    np.savez(path, **arrays)
    return path


def test_npz_geometry_with_object_arrays_or_one_camera_position_is_refused_at_import(cap, tmp_path):
    ragged = np.empty(8, dtype=object)
    ragged[:] = [np.zeros((3, 4))] * 8
    bad = _geometry_npz(cap, tmp_path / "objects.npz", extrinsic=ragged)
    refused(cli("run", cap, "-w", tmp_path / "ws1", *ORACLE, "--set", "geometry=npz", "--set", f"geometry.path={bad}",
                "--until", "geometry"), str(bad), "object arrays")
    from vggtface.synth import geometry_observation, load_capture

    ext = geometry_observation(load_capture(cap, images=False), "none", 0)["extrinsic"]
    same = _geometry_npz(cap, tmp_path / "same.npz", extrinsic=np.repeat(ext[:1], 8, axis=0))
    refused(cli("run", cap, "-w", tmp_path / "ws2", *ORACLE, "--set", "geometry=npz", "--set", f"geometry.path={same}",
                "--until", "geometry"), str(same), "all 8 cameras are identical", "no view has a baseline")


def test_synth_refuses_a_negative_seed(tmp_path):
    refused(cli("synth", tmp_path / "c", "--views", "4", "--seed", "-1"), "--seed -1")
    assert not (tmp_path / "c").exists()


def test_bench_synthetic_refuses_a_bad_set_value_before_preparing(tmp_path):
    t0 = time.perf_counter()
    proc = cli("bench", "synthetic", "--solvers", "ceres-topba", "--set", "ceres-topba.lam=abc",
               "--workdir", tmp_path / "b")
    assert proc.returncode == 2 and "--set ceres-topba.lam=abc" in proc.stderr and "Traceback" not in proc.stderr
    assert "[bench] preparing" not in proc.stderr and time.perf_counter() - t0 < 10


def test_bench_synthetic_refuses_geometry_sets_outside_the_classic_family(tmp_path):
    """--set geometry.* reaches the classic family's oracle alone: with a layout family it is one sentence, exit 2."""
    proc = cli("bench", "synthetic", "--family", "bend", "--solvers", "ceres-topba", "--set",
               "geometry.scene_warp=false", "--workdir", tmp_path / "b")
    assert proc.returncode == 2 and "run it with --family classic alone" in proc.stderr
    assert "Traceback" not in proc.stderr and "[bench] preparing" not in proc.stderr


def test_the_oracle_names_frames_views_when_the_view_count_differs(cap, tmp_path):
    proc = cli("run", cap, "-w", tmp_path / "ws", *ORACLE, "--set", "frames.views=4", "--until", "geometry")
    err = refused(proc, "frames.views")
    assert "max_views" not in err


def test_a_corrupt_capture_json_is_refused(cap, tmp_path):
    folder = _copy(cap, tmp_path / "cap")
    (folder / "capture.json").write_text('{"template": {"config": ')
    proc = cli("run", folder, "-w", tmp_path / "ws", *ORACLE, "--until", "geometry")
    refused(proc, str(folder / "capture.json"), "damaged")
    assert not (tmp_path / "ws" / "frames").exists()  # before any stage ran


def test_plugins_describes_knn_uv_by_its_default_fit():
    proc = cli("plugins")
    assert proc.returncode == 0, proc.stderr
    line = next(line for line in proc.stdout.splitlines() if "knn-uv" in line)
    assert "a weighted affine fit at the vertex UV" in line and "inverse-distance blended" not in line


# batch ------------------------------------------------------------------------------------


def test_batch_reads_a_bom_manifest_dedupes_takes_the_capture_template_and_aligns_its_table(batched):
    proc, root = batched
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    assert "found in sys.modules" not in proc.stderr and "RuntimeWarning" not in proc.stderr
    said = f"given twice with the same settings (captures '{LONG_NAME}' and 'again'): it is computed once"
    assert said in proc.stdout
    assert not (root / "again").exists()
    table = proc.stdout[proc.stdout.index("capture "):].splitlines()
    header, row = table[0], next(line for line in table if line.startswith(LONG_NAME))
    cols = re.split(r"\s{2,}", row.strip())
    assert cols[:2] == [LONG_NAME, "done"] and cols[-1].endswith("mesh.ply"), row  # columns apart, not run together
    assert header.index("status") == row.index("done")
    from vggtface.artifacts import Workspace

    ws = Workspace(str(root / LONG_NAME))
    assert ws.current("template").attrs["plugin"] == "procedural"  # the capture's template, as `vggtface run` takes it
    assert ws.current("mesh") is not None


def test_an_occluder_folder_that_does_not_exist_or_has_no_use_is_refused_before_any_stage(cap, tmp_path):
    (tmp_path / "pre" / "uv").mkdir(parents=True)
    layout = ["--set", "geometry=oracle", "--set", "uv=folder", "--set", f"uv.path={tmp_path / 'pre'}"]
    missing = tmp_path / "hair"
    refused(cli("run", cap, "-w", tmp_path / "ws", *layout, "--set", f"uv.occluder_path={missing}", "--until", "uv"),
            f"the occluder folder {missing} does not exist", "uv.occluder_path")
    missing.mkdir()
    refused(cli("run", cap, "-w", tmp_path / "ws", *layout, "--set", f"uv.occluder_path={missing}",
                "--set", "uv.mask=none", "--until", "uv"), "uv.occluder_path is read with uv.mask=file only")
    assert not (tmp_path / "ws" / "frames").exists()  # refused before any stage ran
