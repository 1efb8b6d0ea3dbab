"""SIGKILL a real `vggtface run` in the middle of a stage; the next run resumes to the same result."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np

from vggtface.artifacts import Workspace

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
