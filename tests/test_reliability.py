"""Reliability: every bad input and fault found by the fault tester (issue 10) gives a clean
answer: one sentence (at most one more line of what to do), a non-zero exit (130 for Ctrl-C),
no traceback, and no completed stage lost; inputs that can be repaired are, with a warning."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from vggtface.artifacts import Workspace
from vggtface.cli import main

from tests import toy_plugins as toy
from tests.helpers import PROJECT_ROOT

TOYS = ["--set", "template=toy", "--set", "frames=toy", "--set", "geometry=toy", "--until", "geometry"]


@pytest.fixture(autouse=True)
def _toys():
    toy.register_all()
    yield


def clean(capsys, argv, match, code=2):
    """Run the CLI in-process; assert a clean error and return its text."""
    capsys.readouterr()
    got = main(argv)
    err = capsys.readouterr().err.strip()
    assert got == code, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert 1 <= len(lines) <= 2 and len(lines[0]) <= 400, err
    assert match in err, err
    return err


@pytest.fixture
def done(capsys, tmp_path):
    """A workspace with template, frames and geometry complete (toys); returns its path."""
    ws = tmp_path / "ws"
    assert main(["run", str(tmp_path), "-w", str(ws), *TOYS]) == 0
    capsys.readouterr()
    return ws


def kept(ws, stages=("template", "frames", "geometry")):
    w = Workspace(ws)
    return all(w.current(s) is not None and w.current(s).verify() == [] for s in stages)


# exit codes ---------------------------------------------------------------------------------
def test_ctrl_c_exits_130_with_one_line_saying_what_was_kept(tmp_path):
    site = tmp_path / "site" / "toys-0.0.dist-info"
    site.mkdir(parents=True)
    (site / "METADATA").write_text("Metadata-Version: 2.1\nName: toys\nVersion: 0.0\n")
    (site / "entry_points.txt").write_text(
        "[vggtface.template]\ntoy = tests.toy_plugins:ToyTemplate\n[vggtface.frames]\ntoy = tests.toy_plugins:ToyFrames\n"
        "[vggtface.geometry]\ntoy = tests.toy_plugins:ToyGeometry\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path / "site"), str(PROJECT_ROOT)]), VGGTFACE_QUIET="1")
    ws = tmp_path / "ws"
    cmd = [sys.executable, "-m", "vggtface", "run", str(tmp_path), "-w", str(ws), *TOYS, "--set", "geometry.sleep=30"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while time.time() < deadline and not ((ws / "geometry").is_dir() and any(p.name.startswith(".tmp-") for p in (ws / "geometry").iterdir())):
        time.sleep(0.02)
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "during stage geometry" in lines[0] and "kept the complete stages template, frames" in lines[0]
    assert kept(ws, ("template", "frames"))


def test_bench_errors_exit_non_zero_and_help_answers(capsys):
    capsys.readouterr()
    assert main(["bench", "synthetic", "--cases", "bogus"]) != 0
    assert "bogus" in capsys.readouterr().err
    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert "synthetic" in out and "vggt" in out and "Unknown" not in out
    clean(capsys, ["bench", "bogus"], "Unknown benchmark 'bogus'")


def test_force_with_a_typo_is_an_error(capsys, done):
    clean(capsys, ["run", str(done.parent), "-w", str(done), "--force", "sovle"], "--force sovle")
    assert kept(done)


# tracebacks that became one sentence ---------------------------------------------------------
def test_read_only_workspace(capsys, done, monkeypatch):
    from vggtface.artifacts import Workspace as W

    def read_only(self, path, me):
        raise PermissionError(13, "Permission denied", path)

    monkeypatch.setattr(W, "_acquire", read_only)
    capsys.readouterr()
    assert main(["run", str(done.parent), "-w", str(done), "--until", "geometry"]) == 0  # fully cached: only reads
    assert capsys.readouterr().out.count("cached") == 3
    clean(capsys, ["run", str(done.parent), "-w", str(done), "--until", "geometry", "--set", "geometry.depth=2"], "is not writable")
    assert kept(done)


def test_workspace_path_that_is_a_file_or_lies_under_one(capsys, tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    clean(capsys, ["run", str(tmp_path), "-w", str(f), *TOYS], "is a file, not a directory")
    clean(capsys, ["run", str(tmp_path), "-w", str(f / "ws"), *TOYS], "lies under the file")
    clean(capsys, ["stage", "list", "-w", str(f)], "is a file")
    assert f.read_text() == "x"


def test_current_json_holding_a_list(capsys, done):
    (done / "geometry" / "current.json").write_text("[1, 2]")
    clean(capsys, ["stage", "list", "-w", str(done)], "current.json is damaged")
    (done / "frames" / "current.json").write_text("[1, 2]")
    clean(capsys, ["stage", "run", "geometry", "-w", str(done)], "frames/current.json is damaged")
    capsys.readouterr()
    assert main(["run", str(done.parent), "-w", str(done), "--until", "geometry"]) == 0  # a run rewrites both from the cache
    assert " s " not in capsys.readouterr().out and kept(done)  # nothing ran (no seconds column)
    assert json.loads((done / "geometry" / "current.json").read_text())["fingerprint"] == Workspace(done).current("geometry").fingerprint


@pytest.mark.parametrize("args, match", [(["--views", "0"], "--views 0"), (["--views", "1"], "--views 1"), (["--size", "0"], "--size 0")])
def test_synth_bad_sizes(capsys, tmp_path, args, match):
    clean(capsys, ["synth", str(tmp_path / "cap"), *args], match)
    assert not (tmp_path / "cap").exists()


def test_verify_and_config_of_a_missing_workspace(capsys, tmp_path):
    clean(capsys, ["verify", str(tmp_path / "none")], "does not exist")
    clean(capsys, ["config", str(tmp_path / "none")], "does not exist")


# import validation ---------------------------------------------------------------------------
def _npz(path, v=2, h=4, w=5, **change):
    k = np.tile(np.array([[10.0, 0, 2], [0, 10.0, 1.5], [0, 0, 1]], np.float32), (v, 1, 1))
    ext = np.tile(np.eye(3, 4, dtype=np.float32), (v, 1, 1))
    ext[:, 2, 3] = 0.5
    ext[:, 0, 3] = 0.1 * np.arange(v)  # the views stand apart (a baseline)
    arrays = {"depth": np.full((v, h, w), 2.0, np.float32), "extrinsic": ext, "intrinsic": k}
    for name, fn in change.items():
        arrays[name] = fn(arrays[name].copy())
    np.savez(path, **arrays)
    return ["--set", "geometry=npz", "--set", f"geometry.path={path}"]


def _set(idx, value):
    def fn(a):
        a[idx] = value
        return a

    return fn


@pytest.mark.parametrize(
    "change, match",
    [
        ({"depth": _set((1, 2, 3), -1.0)}, "holds 1 negative values (first in view 1)"),
        ({"extrinsic": lambda a: a * 0}, "extrinsic of view 0 is no rotation"),
        ({"intrinsic": _set((0, 0, 0), 0.0)}, "intrinsic of view 0 has focal lengths"),
        ({"depth": _set((1,), np.nan)}, "view 1 has no finite depth"),
    ],
)
def test_npz_physically_invalid_is_rejected_at_import(capsys, done, tmp_path, change, match):
    before = (done / "config.json").read_text()
    sets = _npz(tmp_path / "g.npz", **change)
    clean(capsys, ["run", str(done.parent), "-w", str(done), *TOYS, *sets], match)
    assert kept(done) and (done / "config.json").read_text() == before


def test_npz_non_finite_pixels_are_masked_and_counted(capsys, done, tmp_path):
    sets = _npz(tmp_path / "g.npz", depth=_set((0, 1, slice(0, 3)), np.inf))
    capsys.readouterr()
    assert main(["run", str(done.parent), "-w", str(done), *TOYS, *sets]) == 0
    err = capsys.readouterr().err
    assert "3 non-finite pixels of 40" in err and "masked" in err, err
    geo = Workspace(done).current("geometry")
    assert np.all(geo["depth"][0, 1, :3] == 0) and np.all(geo["depth_conf"][0, 1, :3] == 0)
    assert np.isfinite(geo["points"]).all() and np.all(geo["depth"][1] == 2.0)


# frames --------------------------------------------------------------------------------------
def _photos(folder, n, ext=".png"):
    from PIL import Image

    folder.mkdir()
    for i in range(n):
        Image.fromarray(np.full((24, 24, 3), 10 * i, np.uint8)).save(folder / f"p_{i:02d}{ext}")


def test_more_than_16_photos_says_what_was_kept(capsys, tmp_path):
    _photos(tmp_path / "photos", 20)
    capsys.readouterr()
    ws = tmp_path / "ws"
    assert main(["run", str(tmp_path / "photos"), "-w", str(ws), "--set", "template=toy", "--set", "frames=images", "--until", "frames"]) == 0
    err = capsys.readouterr().err
    assert "keeps 16 of 20 photos" in err and "frames.views=0" in err, err
    frames = Workspace(ws).current("frames")
    assert frames.shape("images")[0] == 16
    dropped = frames.attrs["dropped"]
    assert len(dropped) == 4 and all(d["reason"].startswith("not selected") for d in dropped)


def test_heic_photos_are_read(tmp_path):
    import pillow_heif  # a required dependency; the writer below needs its opener registered

    pillow_heif.register_heif_opener()
    _photos(tmp_path / "photos", 3, ".heic")
    ws = tmp_path / "ws"
    assert main(["run", str(tmp_path / "photos"), "-w", str(ws), "--set", "template=toy", "--set", "frames=images", "--until", "frames"]) == 0
    images = Workspace(ws).current("frames")["images"]
    assert images.shape[0] == 3
    np.testing.assert_allclose(images.reshape(3, -1).mean(1), [0, 10, 20], atol=2)


def test_config_json_survives_every_failure_above(capsys, done):
    before = json.loads((done / "config.json").read_text())
    clean(capsys, ["run", str(done.parent), "-w", str(done), *TOYS, "--set", "geometry.bad_views=true"], "geometry")
    assert json.loads((done / "config.json").read_text()) == before and kept(done)


# synthetic captures and the template in use ------------------------------------------------
@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A small capture written by `vggtface synth` (procedural template, 3 views, 96 px)."""
    out = tmp_path_factory.mktemp("synth") / "capture"
    assert main(["synth", str(out), "--views", "3", "--size", "96"]) == 0
    return out


def test_synth_records_its_template_and_the_readme_line_runs_on_it(capsys, capture, tmp_path):
    from vggtface.synth import load_capture

    record = json.loads((capture / "capture.json").read_text())["template"]
    assert record["config"]["plugin"] == "procedural" and len(record["fingerprint"]) == 16
    assert load_capture(capture, images=False).template == record  # also in synthetic.npz's meta
    ws = tmp_path / "ws"
    # the README line as written (until tracks, the first stage that joins template and oracle maps)
    assert main(["run", str(capture), "-w", str(ws), "--set", "geometry=oracle", "--set", "uv=oracle", "--until", "tracks"]) == 0
    w = Workspace(ws)
    assert w.current("template").attrs["plugin"] == "procedural"
    assert w.current("template").fingerprint == record["fingerprint"]
    assert w.current("tracks") is not None


@pytest.mark.parametrize("sets, used", [(["--set", "template=flame-face"], "'flame-face'"),
                                        (["--set", "template=procedural", "--set", "template.spacing=0.006"], "'procedural' (spacing=0.006)")])
def test_oracle_refuses_a_capture_made_with_another_template(capsys, capture, tmp_path, sets, used, shared, monkeypatch):
    monkeypatch.setenv("VGGTFACE_TEMPLATE", str(shared("data", "flame_face", "flame_face_template.ply")))  # flame-face can run
    ws = tmp_path / "ws"
    err = clean(capsys, ["run", str(capture), "-w", str(ws), "--set", "geometry=oracle", "--set", "uv=oracle", *sets], "made with the template 'procedural'")
    assert f"this run uses the template {used}" in err and "--set template=procedural" in err
    assert not (ws / "template").exists()  # refused before the first stage ran


def test_oracle_reads_a_capture_without_a_recorded_template(capsys, capture, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    for p in capture.iterdir():
        (old / p.name).write_bytes(p.read_bytes())
    info = json.loads((old / "capture.json").read_text())
    del info["template"]
    (old / "capture.json").write_text(json.dumps(info))
    assert main(["run", str(old), "-w", str(tmp_path / "ws"), "--set", "template=procedural", "--set", "geometry=oracle",
                 "--set", "uv=oracle", "--until", "uv"]) == 0


# availability before the first stage ---------------------------------------------------------
def _closed_port() -> int:
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_every_missing_piece_is_reported_before_any_stage_runs(capsys, capture, tmp_path, monkeypatch):
    monkeypatch.delenv("PIXEL3DMM_UV_CKPT", raising=False)
    monkeypatch.delenv("PIXEL3DMM_CODE_BASE", raising=False)
    ws = tmp_path / "ws"
    capsys.readouterr()
    assert main(["run", str(capture), "-w", str(ws), "--set", "template=procedural", "--set", f"geometry.weights={tmp_path / 'no.safetensors'}",
                 "--set", f"uv.checkpoint={tmp_path / 'no.ckpt'}", "--set", "uv.mask=none"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("Error: 2 problems, found before any stage ran:")
    assert f"Stage 'geometry' cannot run with plugin 'vggt': VGGT weights file {tmp_path / 'no.safetensors'} does not exist" in err
    assert "Stage 'uv' cannot run with plugin 'pixel3dmm': " in err and "\n    To fix: `vggtface models download pixel3dmm`" in err
    assert len(err.strip().splitlines()) == 4  # the header, the geometry sentence, the uv sentence and its one line of what to do
    assert not ws.exists() or not (ws / "template").exists()  # nothing ran first


def _cli(args, **env):
    full = dict(os.environ, VGGTFACE_QUIET="1", PYTHONPATH=str(PROJECT_ROOT), **env)
    for var in ("HF_HUB_OFFLINE", "VGGTFACE_OFFLINE"):  # these tests are about the network: only what they set
        full.pop(var, None) if var not in env else None
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "vggtface", *args], env=full, capture_output=True, text=True, timeout=120)
    return proc, time.perf_counter() - t0


@pytest.mark.parametrize("offline", ["endpoint", "HF_HUB_OFFLINE"])
def test_no_network_and_no_cached_weights_fail_in_a_second(capture, tmp_path, offline):
    env = {"HF_HOME": str(tmp_path / "hf"), "HF_ENDPOINT": f"http://127.0.0.1:{_closed_port()}"}
    if offline == "HF_HUB_OFFLINE":
        env["HF_HUB_OFFLINE"] = "1"
    start = time.perf_counter()
    proc, seconds = _cli(["run", str(capture), "-w", str(tmp_path / "ws"), "--set", "template=procedural", "--set", "uv=oracle"], **env)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr  # one sentence: what, why, command, path
    rev = "860abec7937da0a4c03c41d3c269c366e82abdf9"
    snap = tmp_path / "hf" / "hub" / "models--facebook--VGGT-1B" / "snapshots" / rev
    assert f"is not at {snap / 'model.safetensors'} and cannot be downloaded" in lines[0]
    assert "(HF_HUB_OFFLINE is set)" in lines[0] or "(127.0.0.1 cannot be reached: no network?)" in lines[0]
    assert "`huggingface-cli download facebook/VGGT-1B model.safetensors --revision 860abec" in lines[0]
    assert seconds < 15, seconds  # the interpreter's start-up; huggingface_hub's retries took 28 s
    assert not (tmp_path / "ws" / "template").exists()


def test_plugins_says_weights_will_be_downloaded_and_lists_allowed_values_and_defaults(tmp_path):
    import socket

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    try:
        port = server.getsockname()[1]
        proc, _ = _cli(["plugins", "geometry"], HF_HOME=str(tmp_path / "hf"), HF_ENDPOINT=f"http://127.0.0.1:{port}")
    finally:
        server.close()
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    block = out[out.index("  vggt (default)"):out.index("  vggt-pointmap")]
    assert f"status: weights not cached; will download about 5 GB from http://127.0.0.1:{port}/facebook/VGGT-1B" in block
    assert "dtype (one of auto|float32|bfloat16|float16) = 'auto'" in block
    assert "level (one of none|low|typical|hard|stress)" in out and "  oracle (default)" not in out
    assert sum(line.strip().startswith(tuple(f"{n} (default)" for n in ("vggt",))) for line in out.splitlines()) == 1


@pytest.mark.parametrize("value, ok", [("cuda:1", True), ("cuda", True), ("cpu", True), ("mps", True), ("auto", True),
                                       ("gpu", False), ("cuda:x", False), ("cuda1", False)])
def test_one_device_syntax_for_geometry_and_uv(value, ok):
    from vggtface.errors import UserError
    from vggtface.registry import load, make_params

    for stage, name in (("geometry", "vggt"), ("uv", "pixel3dmm")):
        plugin = load(stage, name)
        if ok:
            assert make_params(stage, plugin, {"device": value}).device == value
        else:
            with pytest.raises(UserError, match=rf"{stage}\.device"):
                make_params(stage, plugin, {"device": value})


# progress bars --------------------------------------------------------------------------------
def test_no_progress_output_when_not_a_tty(capsys, capture, tmp_path, monkeypatch):
    monkeypatch.delenv("VGGTFACE_PROGRESS", raising=False)
    monkeypatch.delenv("VGGTFACE_QUIET", raising=False)
    capsys.readouterr()
    assert main(["run", str(capture), "-w", str(tmp_path / "ws"), "--set", "geometry=oracle", "--set", "uv=oracle", "--until", "solve"]) == 0
    err = capsys.readouterr().err  # pytest's capture is not a TTY
    assert "━" not in err and "\x1b[" not in err and "running ..." not in err, err


def test_progress_bars_advance_on_a_forced_stream(capsys, capture, tmp_path, monkeypatch):
    import io
    import torch

    from vggtface.plugins.pixel3dmm.ensemble import predict_uv
    from vggtface.progress import enabled, progress

    monkeypatch.delenv("VGGTFACE_QUIET", raising=False)
    monkeypatch.setenv("VGGTFACE_PROGRESS", "1")
    stream = io.StringIO()
    assert enabled(stream) and list(progress(range(0, 5, 2), "uv: batches", total=5, weight=lambda s: min(5, s + 2) - s, stream=stream)) == [0, 2, 4]
    text = stream.getvalue()
    assert all(f"{k}/5" in text for k in (2, 4, 5)) and "uv: batches" in text  # by the units of each batch
    monkeypatch.setenv("VGGTFACE_QUIET", "1")
    assert not enabled(stream)
    monkeypatch.delenv("VGGTFACE_QUIET")

    capsys.readouterr()
    uv = predict_uv(lambda x: torch.zeros(x.shape[0], 1, 2, 8, 8), np.zeros((5, 8, 8, 3), np.float32), batch_size=2)
    err = capsys.readouterr().err
    assert uv.shape == (5, 8, 8, 2) and "uv: Pixel3DMM (images)" in err and "4/5" in err and "5/5" in err
    assert main(["run", str(capture), "-w", str(tmp_path / "ws"), "--set", "geometry=oracle", "--set", "uv=oracle", "--until", "solve"]) == 0
    err = capsys.readouterr().err
    assert "frames: reading photos" in err and "3/3" in err and "solve: rounds" in err


def test_timm_and_facer_missing_is_one_sentence_and_one_line(capsys, capture, tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n in ("timm", "facer") else real(n, *a))
    (tmp_path / "uv.ckpt").write_bytes(b"a checkpoint stand-in")  # the weights are there; the packages are not
    err = clean(capsys, ["run", str(capture), "-w", str(tmp_path / "ws"), "--set", "template=procedural", "--set", "geometry=oracle",
                         "--set", f"uv.checkpoint={tmp_path / 'uv.ckpt'}"], "uv=pixel3dmm needs the timm package")
    first, fix = err.splitlines()
    assert "pyfacer" not in err and first.count(". ") == 0 and first.endswith(".")  # without pyfacer: the fallback mask
    assert fix.startswith("To fix: `pip install 'vggtface[models]'`") and len(err) < 450, len(err)


# the Python API --------------------------------------------------------------------------------
def test_api_run_then_cli_run_is_a_full_cache_hit(capsys, capture, tmp_path):
    from vggtface import api
    from vggtface.errors import UserError

    ws = tmp_path / "ws"
    sets = ["geometry=oracle", "uv=oracle", "tracks.k=6"]
    outcomes = api.run(capture, ws, sets=sets, until="mesh")
    assert [o.stage for o in outcomes] == ["template", "frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh"]
    assert all(o.status == "ran" for o in outcomes)
    capsys.readouterr()
    assert main(["run", str(capture), "-w", str(ws), *[a for s in sets for a in ("--set", s)], "--until", "mesh"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.strip().split()[:1] and line.split()[0] in ORDER_]
    assert [r[0] for r in rows] == [o.stage for o in outcomes] and all("cached" in r for r in rows), out
    assert [r[-1] for r in rows] == [o.fingerprint for o in outcomes]  # the same fingerprints

    mesh = api.open_artifact(ws, "mesh")
    assert mesh.fingerprint == outcomes[-1].fingerprint and mesh["vertices"].shape[1] == 3
    assert mesh.attrs["frame"] == "template" and "mesh.ply" in mesh.files()
    import warnings

    with warnings.catch_warnings():  # zarr warns 'Object at files is not recognized' on a walk; the API does not
        warnings.simplefilter("error")
        assert "vertices" in mesh.names() and {"images/view_000.jpg", "images/view_002.jpg"} <= set(mesh.files())
    assert api.config(ws)["tracks"]["k"] == 6
    again = api.run_stage("tracks", ws, sets=["k=8"])
    assert again.status == "ran" and api.open_artifact(ws, "tracks").attrs["params"]["k"] == 8
    assert api.open_artifact(ws, "tracks", outcomes[4].fingerprint).attrs["params"]["k"] == 6
    with pytest.raises(UserError, match="no complete 'tracks' store 0000"):
        api.open_artifact(ws, "tracks", "0000000000000000")
    with pytest.raises(UserError, match="Unknown stage 'bogus'"):
        api.run(capture, ws, config={"bogus": "x"})


ORDER_ = ("template", "frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh", "texture")


def test_stage_run_of_an_oracle_checks_the_template_too(capsys, capture, tmp_path, shared, monkeypatch):
    monkeypatch.setenv("VGGTFACE_TEMPLATE", str(shared("data", "flame_face", "flame_face_template.ply")))
    ws = tmp_path / "ws"
    assert main(["run", str(capture), "-w", str(ws), "--set", "geometry=oracle", "--set", "uv=oracle", "--until", "uv"]) == 0
    before = Workspace(ws).current("geometry").fingerprint
    # a --set for another stage is refused by `stage run` (it would be ignored) ...
    clean(capsys, ["stage", "run", "geometry", "-w", str(ws), "--set", "template=flame-face"],
          "runs only the geometry stage")
    # ... so the template changes through its own stage, and the oracle stages then refuse it
    assert main(["stage", "run", "template", "-w", str(ws), "--set", "template=flame-face"]) == 0
    clean(capsys, ["stage", "run", "geometry", "-w", str(ws), "--set", "level=low"],
          "made with the template 'procedural'")
    clean(capsys, ["stage", "run", "tracks", "-w", str(ws)], "this run uses the template 'flame-face'")
    assert Workspace(ws).current("geometry").fingerprint == before and Workspace(ws).current("tracks") is None


def test_template_download_is_announced_and_fails_at_once_without_network(tmp_path):
    import http.server
    import threading

    from vggtface.plugins.template.flame_face import FlameFaceParams, FlameFaceTemplate

    plugin = FlameFaceTemplate()
    down = FlameFaceParams(cache_dir=str(tmp_path / "cache"), base_url=f"http://127.0.0.1:{_closed_port()}/assets")
    t0 = time.perf_counter()
    why = plugin.availability(down)
    assert time.perf_counter() - t0 < 2 and "are not cached and 127.0.0.1" in why and "cannot be reached" in why
    assert len(why.splitlines()) == 2 and why.splitlines()[1].startswith("To fix: set template.path")
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        up = FlameFaceParams(cache_dir=str(tmp_path / "cache"), base_url=f"http://127.0.0.1:{httpd.server_address[1]}/assets")
        assert plugin.availability(up) is None
        note = plugin.notice(up)
        assert note.startswith("template files not cached; will download flame_template.ply, flame_template_uvs.npy from http://127.0.0.1:")
    finally:
        httpd.shutdown()
        httpd.server_close()
