"""SIGKILL a real `vggtface run` in the middle of a stage; the next run resumes to the same result.
Ctrl-C exits 130 with one line saying what was kept."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np

from vggtface.artifacts import Workspace

from tests.cli_support import TOYS, kept
from tests.helpers import PROJECT_ROOT


def _toy_site(site):
    dist = site / "vggtface_toys-0.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: vggtface-toys\nVersion: 0.0\n")
    (dist / "entry_points.txt").write_text(
        "[vggtface.template]\ntoy = tests.toy_plugins:ToyTemplate\n"
        "[vggtface.frames]\ntoy = tests.toy_plugins:ToyFrames\n"
        "[vggtface.geometry]\ntoy = tests.toy_plugins:ToyGeometry\n"
    )


def _cmd(ws, sleep):
    return [
        sys.executable, "-m", "vggtface", "run", str(ws), "-w", str(ws), "--until", "geometry",
        "--set", "template=toy", "--set", "frames=toy", "--set", "geometry=toy",
        "--set", "frames.views=3", "--set", f"geometry.sleep={sleep}",
    ]


def test_sigkill_mid_stage_then_resume(tmp_path):
    site = tmp_path / "site"
    _toy_site(site)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(PROJECT_ROOT)]), VGGTFACE_QUIET="1")
    ws_path = tmp_path / "ws"
    ws_path.mkdir()
    proc = subprocess.Popen(_cmd(ws_path, 2.0), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    tmp_store = None
    while time.time() < deadline:  # wait until the geometry stage is running (its temporary store exists)
        gdir = ws_path / "geometry"
        found = [p for p in gdir.iterdir() if p.name.startswith(".tmp-")] if gdir.exists() else []
        if found:
            tmp_store = found[0]
            break
        time.sleep(0.02)
    assert tmp_store is not None, proc.communicate()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL

    ws = Workspace(ws_path)
    assert ws.current("frames") is not None  # the completed stage survived
    assert ws.current("geometry") is None and ws.runs("geometry") == []  # nothing trusted from the killed one
    assert (ws_path / ".vggtface.lock").exists()  # a stale lock was left behind ...

    again = subprocess.run(_cmd(ws_path, 2.0), env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr  # ... and the next run takes it over
    assert "cached" in again.stdout.splitlines()[1]  # frames re-used
    assert not any(p.name.startswith(".tmp-") for p in (ws_path / "geometry").iterdir())
    resumed = ws.current("geometry")

    clean = tmp_path / "clean"
    clean.mkdir()
    ref = subprocess.run(_cmd(clean, 2.0), env=env, capture_output=True, text=True, timeout=120)
    assert ref.returncode == 0, ref.stderr
    # the clean run has another input path (so other fingerprints): compare the arrays
    np.testing.assert_array_equal(resumed["depth"], Workspace(clean).current("geometry")["depth"])


def _wait_for_temporary(ws_path, proc, timeout=60.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        gdir = ws_path / "geometry"
        if gdir.exists() and any(p.name.startswith(".tmp-") for p in gdir.iterdir()):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    raise AssertionError(f"geometry never started: {proc.communicate()}")


def _env(tmp_path, **extra):
    site = tmp_path / "site"
    if not site.exists():
        _toy_site(site)
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(PROJECT_ROOT)]), VGGTFACE_QUIET="1", **extra)


def test_ctrl_c_mid_stage_exits_130_keeps_upstream_and_cleans_up(tmp_path):
    ws_path = tmp_path / "ws"
    ws_path.mkdir()
    # SIGINT is ignored in a child of a background job unless reset: Python then never installs its handler
    proc = subprocess.Popen(
        _cmd(ws_path, 30.0), env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    _wait_for_temporary(ws_path, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "re-run to resume" in err
    ws = Workspace(ws_path)
    assert ws.current("frames") is not None and ws.current("geometry") is None
    assert not any(p.name.startswith(".tmp-") for p in (ws_path / "geometry").iterdir())  # removed on the way out
    assert not (ws_path / ".vggtface.lock").exists()  # released, unlike after SIGKILL


def test_killed_forced_rerun_keeps_the_previous_store(tmp_path):
    ws_path = tmp_path / "ws"
    ws_path.mkdir()
    done = subprocess.run(_cmd(ws_path, 0.0), env=_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    ws = Workspace(ws_path)
    fp = ws.current("geometry").fingerprint
    forced = subprocess.Popen(
        _cmd(ws_path, 0.0) + ["--force", "geometry"],
        env=_env(tmp_path, VGGTFACE_TOY_SLEEP="30"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    _wait_for_temporary(ws_path, forced)
    os.kill(forced.pid, signal.SIGKILL)
    forced.wait()
    assert ws.current("geometry").fingerprint == fp  # the complete store is still the one in use
    np.testing.assert_array_equal(ws.current("geometry")["depth"], 7.0)
    again = subprocess.run(_cmd(ws_path, 0.0), env=_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    assert "cached" in again.stdout.splitlines()[2]  # geometry served from the previous store


_DIE_IN_COMMIT = """
import os, sys
from tests import toy_plugins as toy
from vggtface.config import merge
from vggtface.pipeline import Pipeline

real = os.rename
def rename(src, dst):
    name = os.path.basename(str(src))
    if name.startswith(".tmp-") and not name.startswith(".tmp-old-"):
        os._exit(137)  # killed after the old store left its place, before the new one took it
    return real(src, dst)
toy.register_all()
os.rename = rename
pipe = Pipeline(sys.argv[1], merge(toy.TOY_CONFIG, {"frames": {"views": 3}}))
pipe.run(["template", "frames", "geometry"], force={"geometry"})
"""


def test_kill_inside_the_replacement_window_of_commit_keeps_the_previous_store(tmp_path):
    from vggtface.config import merge
    from vggtface.pipeline import Pipeline

    from tests import toy_plugins as toy

    toy.register_all()
    cfg = merge(toy.TOY_CONFIG, {"frames": {"views": 3}})
    ws_path = tmp_path / "ws"
    first = {o.stage: o for o in Pipeline(ws_path, cfg).run(["template", "frames", "geometry"])}
    dead = subprocess.run(
        [sys.executable, "-c", _DIE_IN_COMMIT, str(ws_path)],
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert dead.returncode == 137, dead.stderr
    toy.CALLS.clear()
    again = {o.stage: o for o in Pipeline(ws_path, cfg).run(["template", "frames", "geometry"])}
    assert again["geometry"].status == "cached" and toy.CALLS == {}
    assert again["geometry"].fingerprint == first["geometry"].fingerprint
    ws = Workspace(ws_path)
    np.testing.assert_array_equal(ws.current("geometry")["depth"], 7.0)
    assert sorted(p.name for p in (ws_path / "geometry").iterdir()) == [
        f"{first['geometry'].fingerprint}.zarr",
        "current.json",
    ]


def test_ctrl_c_exits_130_with_one_line_saying_what_was_kept(tmp_path):
    site = tmp_path / "site" / "toys-0.0.dist-info"
    site.mkdir(parents=True)
    (site / "METADATA").write_text("Metadata-Version: 2.1\nName: toys\nVersion: 0.0\n")
    (site / "entry_points.txt").write_text(
        "[vggtface.template]\ntoy = tests.toy_plugins:ToyTemplate\n[vggtface.frames]\ntoy = "
        "tests.toy_plugins:ToyFrames\n"
        "[vggtface.geometry]\ntoy = tests.toy_plugins:ToyGeometry\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path / "site"), str(PROJECT_ROOT)]), VGGTFACE_QUIET="1")
    ws = tmp_path / "ws"
    cmd = [sys.executable, "-m", "vggtface", "run", str(tmp_path), "-w", str(ws), *TOYS, "--set", "geometry.sleep=30"]
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 60
    while time.time() < deadline and not (
        (ws / "geometry").is_dir() and any(p.name.startswith(".tmp-") for p in (ws / "geometry").iterdir())
    ):
        time.sleep(0.02)
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "during stage geometry" in lines[0] and "kept the complete stages template, frames" in lines[0]
    assert kept(ws, ("template", "frames"))
