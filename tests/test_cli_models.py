"""`vggtface models`, `vggtface models download` and a run's downloads on first use, through the
installed `vggtface` command in a subprocess, against a local HTTP server (the URLs pointed there
with VGGTFACE_MODELS_URL_<NAME>); caches in the test's folder."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.download_server import ModelServer
from tests.helpers import PROJECT_ROOT

VGGTFACE = shutil.which("vggtface", path=str(Path(sys.executable).parent))
TOY = b"\x2a" + os.urandom(5000)


@pytest.fixture
def env(tmp_path):
    site = tmp_path / "site"
    dist = site / "vggtface_toy_weights-0.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: vggtface-toy-weights\nVersion: 0.0\n")
    (dist / "entry_points.txt").write_text(
        "[vggtface.template]\ntoy = tests.toy_plugins:ToyTemplate\n"
        "[vggtface.frames]\ntoy = tests.toy_plugins:ToyFrames\n"
        "[vggtface.geometry]\ntoy-weights = tests.toy_weights:ToyWeightsGeometry\n"
    )
    out = {k: v for k, v in os.environ.items() if not k.startswith(("VGGTFACE_", "HF_", "TORCH_HOME"))}
    out.update(
        PYTHONPATH=os.pathsep.join([str(site), str(PROJECT_ROOT)]),
        VGGTFACE_QUIET="1",
        VGGTFACE_CACHE=str(tmp_path / "cache"),
        TORCH_HOME=str(tmp_path / "torch"),
        HF_HOME=str(tmp_path / "hf"),
    )
    return out


def _run(args, env, **extra):
    assert VGGTFACE, "the vggtface entry point is not installed in this environment"
    return subprocess.run([VGGTFACE, *args], env={**env, **extra}, capture_output=True, text=True, timeout=120)


def _toy_run(ws, *more):
    return [
        "run",
        str(ws),
        "-w",
        str(ws),
        "--until",
        "geometry",
        "--set",
        "template=toy",
        "--set",
        "frames=toy",
        "--set",
        "geometry=toy-weights",
        *more,
    ]


def test_run_downloads_a_missing_model_first_and_offline_says_how_to_get_it(tmp_path, env):
    from vggtface.artifacts import Workspace

    ws = tmp_path / "ws"
    ws.mkdir()
    target = tmp_path / "cache" / "models" / "toy" / "toy.bin"
    with ModelServer(TOY) as srv:
        env["VGGTFACE_MODELS_URL_TOY_NET"] = srv.url("toy.bin")
        proc = _run(_toy_run(ws), env)
        assert proc.returncode == 0, proc.stderr
        first = proc.stderr.splitlines()[0]
        assert (
            first
            == f"Downloading the toy network file toy.bin (size unknown) from {srv.url('toy.bin')} "
            f"(VGGTFACE_MODELS_URL_TOY_NET) to {target}"
        )
        assert target.read_bytes() == TOY
        assert float(Workspace(ws).current("geometry")["depth"][0, 0, 0]) == 42.0  # the plugin read the downloaded file
        again = _run(_toy_run(ws), env)
        assert again.returncode == 0 and "Downloading" not in again.stderr and len(srv.requests) == 1

        target.unlink()
        for how in ({"args": ["--offline"]}, {"env": {"VGGTFACE_OFFLINE": "1"}}):
            proc = _run(_toy_run(ws, *how.get("args", [])), env, **how.get("env", {}))
            assert proc.returncode == 2, proc.stderr
            lines = proc.stderr.strip().splitlines()
            assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
            assert lines[0].startswith(
                "Error: Stage 'geometry' cannot run with plugin 'toy-weights': the toy network file toy.bin "
                f"(size unknown) is not at {target} and cannot be downloaded (offline mode is on"
            )
            assert f"`curl -L -o toy.bin {srv.url('toy.bin')}`" in lines[0] and lines[0].endswith(
                f"and put it at {target}."
            )
        assert len(srv.requests) == 1 and not target.exists()

        proc = _run(["stage", "run", "geometry", "-w", str(ws)], env)  # `stage run` fetches it too
        assert proc.returncode == 0, proc.stderr
        assert proc.stderr.startswith("Downloading the toy network file") and target.read_bytes() == TOY


def test_models_lists_what_the_default_plugins_need_and_where(tmp_path, env):
    proc = _run(["models"], env)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert out.startswith(f"Model files of the default plugins (user cache {tmp_path / 'cache'}):")
    snap = (
        tmp_path / "hf" / "hub" / "models--facebook--VGGT-1B" / "snapshots" / "860abec7937da0a4c03c41d3c269c366e82abdf9"
    )
    for text in (
        "[vggt] VGGT-1B network (geometry=vggt)",
        f"path:    {snap / 'model.safetensors'}",
        "about 5 GB",
        "licence: CC BY-NC 4.0 (non-commercial use only)",
        "[pixel3dmm] Pixel3DMM UV network (uv=pixel3dmm)",
        f"path:    {tmp_path / 'cache' / 'models' / 'pixel3dmm' / 'uv.ckpt'}",
        "source:  Google Drive file 1SDV_8_qWTe__rX_8e4Fi-BE3aES0YzJY",
        "about 2.1 GB",
        f"path:    {tmp_path / 'torch' / 'hub' / 'checkpoints' / 'mobilenet0.25_Final.pth'}",
        f"path:    {tmp_path / 'torch' / 'hub' / 'checkpoints' / 'face_parsing.farl.celebm.main_ema_181500_jit.pt'}",
    ):
        assert text in out, text
    assert out.count("state:   missing") == 4
    assert _run(["models", "list"], env).stdout == out
    other = _run(["models", "--set", "geometry.hub_repo=facebook/VGGT-1B-Commercial"], env).stdout
    assert "models--facebook--VGGT-1B-Commercial" in other and "VGGT License" in other


def test_models_download_facer_puts_the_files_where_torch_hub_looks(tmp_path, env):
    det, par = b"det" + os.urandom(3000), b"par" + os.urandom(7000)
    hub = tmp_path / "torch" / "hub" / "checkpoints"
    with ModelServer(det) as s1, ModelServer(par) as s2:
        env.update(
            VGGTFACE_MODELS_URL_FACER_DETECTOR=s1.url("mobilenet0.25_Final.pth"),
            VGGTFACE_MODELS_URL_FACER_PARSER=s2.url("parser.pt"),
        )
        proc = _run(["models", "download", "facer"], env)
        assert proc.returncode == 0, proc.stderr
    assert (hub / "mobilenet0.25_Final.pth").read_bytes() == det
    assert (hub / "face_parsing.farl.celebm.main_ema_181500_jit.pt").read_bytes() == par
    assert f"sha256 {hashlib.sha256(par).hexdigest()[:16]}..." in proc.stdout
    listing = _run(["models"], env).stdout  # env still names the mirrors: their files are held to their own size
    assert listing.count("state:   present, sha256") == 2 and listing.count("state:   missing") == 2
    (hub / "mobilenet0.25_Final.pth").write_bytes(b"x" + det[1:])
    assert "CHECKSUM MISMATCH" in _run(["models", "--verify"], env).stdout


def test_models_download_offline_and_unknown_names_are_one_sentence(tmp_path, env):
    proc = _run(["models", "download", "pixel3dmm"], env, VGGTFACE_OFFLINE="1")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    target = tmp_path / "cache" / "models" / "pixel3dmm" / "uv.ckpt"
    assert len(lines) == 1 and lines[0].startswith(
        f"Error: The Pixel3DMM UV network file uv.ckpt (about 2.1 GB) is not at {target}"
    )
    assert "`gdown 1SDV_8_qWTe__rX_8e4Fi-BE3aES0YzJY -O uv.ckpt`" in lines[0]
    assert lines[0].endswith(f"put it at {target}, or set uv.checkpoint=/path/to/uv.ckpt.")
    proc = _run(["models", "download", "vgg"], env)
    assert (
        proc.returncode == 2
        and proc.stderr.strip() == "Error: Unknown model group 'vgg'; choose from facer, pixel3dmm, vggt, all."
    )


def test_plugins_agrees_with_the_run_about_offline_weights(tmp_path, env):
    proc = _run(["plugins", "uv"], env, VGGTFACE_OFFLINE="1")
    assert proc.returncode == 0, proc.stderr
    block = proc.stdout[proc.stdout.index("  pixel3dmm (default)") :]
    status = next(line for line in block.splitlines() if line.strip().startswith("status:"))
    assert "unavailable: the Pixel3DMM UV network file uv.ckpt (about 2.1 GB) is not at" in status
    assert "cannot be downloaded (offline mode is on" in status and "`vggtface models download pixel3dmm`" in status


def test_batch_offline_reaches_its_workers(tmp_path, env):
    (tmp_path / "cap1").mkdir()
    args = [
        "batch",
        str(tmp_path / "cap1"),
        "-w",
        str(tmp_path / "root"),
        "--until",
        "geometry",
        "--set",
        "template=toy",
        "--set",
        "frames=toy",
        "--set",
        "geometry=toy-weights",
        "--offline",
    ]
    proc = _run(args, env)
    assert proc.returncode == 0, proc.stderr  # a failed capture is reported, not fatal (no --strict)
    summary = (tmp_path / "root" / "batch.csv").read_text()
    assert "cap1,failed" in summary and "cannot be downloaded (offline mode is on, by --offline" in summary
    assert not (tmp_path / "cache" / "models" / "toy" / "toy.bin").exists()
