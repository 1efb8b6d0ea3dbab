"""`vggtface batch --executor ray` on a local Ray cluster (2 CPUs, no GPU: the model actors
declare num_gpus=0): the same stores as `vggtface run`, the broken capture reported, and a
killed actor replaced with its capture retried."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from tests.batch_support import (
    BROKEN_SENTENCE,
    NAMES,
    SETS,
    UNTIL,
    captures,
    mesh_arrays,
    reference,
    stage_fingerprints,
)
from vggtface.batch import run_batch
from vggtface.errors import UserError

ray = pytest.importorskip("ray", reason="Ray is the optional extra vggtface[ray] (CI installs it)")


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, num_gpus=0, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def test_ray_batch_equals_run_and_survives_a_killed_actor(cluster, tmp_path_factory, tmp_path):
    base = tmp_path_factory.getbasetemp()
    caps = captures(base)
    root = tmp_path / "root"
    killed: dict = {}

    def on_event(kind, info):  # kill the uv actor the first time it starts on c1
        if kind == "dispatch" and info["capture"] == "c1" and info["phase"] == "uv" and not killed:
            folder = root / "c1" / "uv"
            deadline = time.time() + 30
            while time.time() < deadline and not (
                folder.is_dir() and any(p.name.startswith(".tmp-") for p in folder.iterdir())
            ):
                time.sleep(0.002)
            os.kill(info["pid"], signal.SIGKILL)
            killed["pid"] = info["pid"]

    summary = run_batch(
        [str(caps[n]) for n in (*NAMES, "broken")], root, sets=SETS, until=UNTIL, executor="ray", on_event=on_event
    )
    rows = {r["name"]: r for r in summary.rows}
    assert [rows[n]["status"] for n in NAMES] == ["done"] * 3, [rows[n]["error"] for n in NAMES]
    assert rows["c1"]["attempts"] == 2 and rows["c0"]["attempts"] == 1  # the killed uv phase ran again on a fresh actor
    uv = next(w for w in summary.workers if w["pool"] == "uv")
    assert killed["pid"] == uv["pids"][0] and len(uv["pids"]) == 2
    assert rows["broken"]["status"] == "failed" and rows["broken"]["error"].startswith(BROKEN_SENTENCE)
    assert {w["pool"] for w in summary.workers} == {"geometry", "uv", "cpu"}
    for name in NAMES:
        ref = reference(base, name)
        assert stage_fingerprints(root / name) == stage_fingerprints(ref)
        got, want = mesh_arrays(root / name), mesh_arrays(ref)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])
    assert not list((root / "c1").rglob(".tmp-*"))

    # more workers than the cluster can place is refused up front (instead of waiting forever)
    with pytest.raises(UserError, match="the Ray cluster has 2 CPUs and 0 GPUs"):
        run_batch([str(caps["c0"])], tmp_path / "r2", sets=SETS, executor="ray", workers={"cpu": 4})
