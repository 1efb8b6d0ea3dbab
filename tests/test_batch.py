"""`vggtface batch` with the local executor: results equal to `vggtface run`, a broken capture
reported while the others go on, a re-run that does no work, --status, manifests, model
workers that load their weights once, and a worker killed mid-stage."""

from __future__ import annotations

import csv
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.pixel3dmm_support import write_tiny_checkpoint
from tests.batch_support import (
    BROKEN_SENTENCE,
    NAMES,
    SETS,
    UNTIL,
    captures,
    mesh_arrays,
    reference,
    set_args,
    stage_fingerprints,
)
from vggtface.artifacts import LOCK_NAME, Workspace
from vggtface.batch import Capture, captures_from_inputs, read_manifest, read_status, run_batch
from vggtface.batch.plan import parse_workers, phases
from vggtface.cli import main
from vggtface.errors import UserError
from vggtface.stages import ORDER


def _stores(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*.zarr") if p.parent.parent.parent == root)


def test_local_batch_equals_run_reports_the_broken_capture_and_resumes(tmp_path_factory, tmp_path, capsys):
    base = tmp_path_factory.getbasetemp()
    caps = captures(base)
    root = tmp_path / "root"
    args = [
        "batch",
        *(str(caps[n]) for n in (*NAMES, "broken")),
        "-w",
        str(root),
        "--until",
        UNTIL,
        *set_args(),
        "--workers",
        "cpu=1",
    ]
    assert main(args) == 0  # a failed capture is reported, not an error exit (without --strict)
    out = capsys.readouterr()
    assert "3 done, 0 cached, 1 failed" in out.out and "1 of 4 captures failed: broken." in out.err

    rows = {r["name"]: r for r in read_status(str(root))}
    assert list(rows) == [*NAMES, "broken"]
    for name in NAMES:  # the same stores as `vggtface run` on each capture: fingerprints and arrays
        ref = reference(base, name)
        assert stage_fingerprints(root / name) == stage_fingerprints(ref)
        got, want = mesh_arrays(root / name), mesh_arrays(ref)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])
        row = rows[name]
        assert row["status"] == "done" and row["attempts"] == "1" and row["error"] == ""
        assert row["ran"].split() == ORDER[: ORDER.index(UNTIL) + 1]
        solve = Workspace(ref).current("solve")
        assert float(row["rmse_px"]) == pytest.approx(solve.attrs["report"]["rmse_px"]["after"])
        assert row["mesh"].endswith("mesh.ply") and Path(row["mesh"]).is_file()
        assert float(row["s_solve"]) == pytest.approx(
            float(Workspace(root / name).current("solve").attrs["seconds"]), abs=1e-3
        )
    broken = rows["broken"]
    assert broken["status"] == "failed" and broken["error"].startswith(BROKEN_SENTENCE) and broken["mesh"] == ""
    assert not (root / "broken" / "frames").exists() or not any((root / "broken" / "frames").glob("*.zarr"))

    # --status reads the table back
    assert main(["batch", "--status", str(root)]) == 0
    status = capsys.readouterr().out
    assert all(n in status for n in NAMES) and BROKEN_SENTENCE in status and "3 done, 0 cached, 1 failed" in status

    # a re-run does no work: every stage cached, no new store, and it says so; --strict exits 1 for the broken one
    before = _stores(root)
    assert main([*args, "--strict"]) == 1
    out = capsys.readouterr()
    assert (
        "0 done, 3 cached, 1 failed" in out.out
        and "nothing recomputed: every stage of the 3 finished captures was cached" in out.out
    )
    assert _stores(root) == before
    rows = {r["name"]: r for r in read_status(str(root))}
    assert [rows[n]["status"] for n in NAMES] == ["cached"] * 3 and all(rows[n]["ran"] == "" for n in NAMES)

    # and a capture done by the batch is a full cache hit for `vggtface run` on its workspace
    assert main(["run", str(caps["c0"]), "-w", str(root / "c0"), "--until", UNTIL, *set_args()]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("  ") and "output:" not in line]
    assert len(lines) == ORDER.index(UNTIL) + 1 and all("cached" in line for line in lines)


def test_manifests_names_and_per_capture_sets(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "list.txt").write_text("# subjects\na  subj-a --set solve.lam=3\n\n'a' --set=tracks.k=4\n")
    caps = read_manifest(tmp_path / "list.txt")
    assert [(c.input, c.name, c.sets) for c in caps] == [
        (str(tmp_path / "a"), "subj-a", ["solve.lam=3"]),
        (str(tmp_path / "a"), "", ["tracks.k=4"]),
    ]
    (tmp_path / "m.csv").write_text("input,name,set\na,x1,solve.lam=3; tracks.k=4\na,,\n")
    caps = captures_from_inputs([str(tmp_path / "m.csv")])
    assert [(c.name, c.sets) for c in caps] == [("x1", ["solve.lam=3", "tracks.k=4"]), ("", [])]
    with pytest.raises(UserError, match="has no 'input' column"):
        (tmp_path / "bad.csv").write_text("path,name\na,b\n")
        read_manifest(tmp_path / "bad.csv")
    with pytest.raises(UserError, match="not usable as a folder name"):
        (tmp_path / "bad.txt").write_text("a ../escape\n")
        read_manifest(tmp_path / "bad.txt")
    assert parse_workers(["cpu=3,geometry=1", "uv=2"]) == {"cpu": 3, "geometry": 1, "uv": 2}
    with pytest.raises(UserError, match="--workers 'gpu=1'"):
        parse_workers(["gpu=1"])
    assert [p.name for p in phases()] == ["prepare", "geometry", "uv", "finish"]
    assert [p.stages for p in phases("uv")][-1] == ("uv",)


def test_cli_user_errors_exit_2(tmp_path, capsys):
    assert main(["batch", str(tmp_path), "-w", str(tmp_path / "r"), "--set", "nosuch.x=1"]) == 2
    assert "unknown stage 'nosuch'" in capsys.readouterr().err
    assert main(["batch", "--status", str(tmp_path / "none")]) == 2
    assert "has no batch.csv" in capsys.readouterr().err
    assert main(["batch", str(tmp_path), "-w", str(tmp_path / "r"), "--executor", "dask"]) == 2
    assert "--executor dask: use local or ray" in capsys.readouterr().err


@pytest.fixture
def tiny_models(tmp_path):
    """Tiny random VGGT and Pixel3DMM checkpoints (the real networks, small sizes)."""
    import torch
    from safetensors.torch import save_file

    from vggtface.plugins.vggt.config import PRESETS
    from vggtface.plugins.vggt.model import build_model, init_random_

    model = init_random_(build_model(PRESETS["tiny"], point_head=False), seed=7)
    with torch.no_grad():
        model.camera_head.pose_branch.fc2.bias[7:] = 1.2
    vggt = tmp_path / "tiny.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(vggt))
    ckpt = write_tiny_checkpoint(tmp_path / "uv.ckpt", seed=1)  # a small random Pixel3DMM UV network
    return [
        f"geometry.weights={vggt}",
        "geometry.preset=tiny",
        "geometry.image_size=56",
        "geometry.device=cpu",
        "uv=pixel3dmm",
        f"uv.checkpoint={ckpt}",
        "uv.mask=none",
        "uv.device=cpu",
        "uv.mirror_ensemble=false",
    ]


def test_model_workers_load_their_weights_once(tmp_path_factory, tmp_path, tiny_models):
    caps = captures(tmp_path_factory.getbasetemp())
    names = NAMES[:2]
    summary = run_batch(
        [Capture(str(caps[n])) for n in names],
        tmp_path / "root",
        sets=["template=procedural", *tiny_models],
        until="uv",
        workers={"geometry": 1, "uv": 1, "cpu": 1},
    )
    assert [r["status"] for r in summary.rows] == ["done"] * 2, [r["error"] for r in summary.rows]
    workers = {w["id"]: w for w in summary.workers}
    assert workers["geometry-0"]["tasks"] == 2 and workers["geometry-0"]["loads"] == {"vggt": 1}
    assert workers["uv-0"]["tasks"] == 2 and workers["uv-0"]["loads"] == {"pixel3dmm": 1}
    assert workers["cpu-0"]["loads"] == {}  # the CPU stages load no network
    for n in names:  # each capture's geometry really came from the tiny network
        art = Workspace(tmp_path / "root" / n).current("geometry")
        assert art.attrs["backbone"]["preset"] == "tiny" and art["depth"].shape[1:] == (56, 56)


def _kill_when_running(root: Path, capture: str, stage: str, pid_box: dict, killed: dict) -> threading.Thread:
    """SIGKILL the worker of ``capture`` as soon as its ``stage`` store is being written."""

    def watch():
        deadline = time.time() + 60
        folder = root / capture / stage
        while time.time() < deadline:
            if pid_box.get("pid") and folder.is_dir() and any(p.name.startswith(".tmp-") for p in folder.iterdir()):
                os.kill(pid_box["pid"], signal.SIGKILL)
                killed["pid"] = pid_box["pid"]
                return
            time.sleep(0.002)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def test_a_worker_killed_mid_stage_is_replaced_and_its_capture_retried(tmp_path_factory, tmp_path):
    base = tmp_path_factory.getbasetemp()
    caps = captures(base)
    root = tmp_path / "root"
    pid_box: dict = {}
    killed: dict = {}
    watcher = None
    target = {"phase": "finish", "stage": "solve"}

    def on_event(kind, info):
        nonlocal watcher
        if kind == "dispatch" and info["capture"] == "c1" and info["phase"] == target["phase"] and watcher is None:
            pid_box["pid"] = info["pid"]
            watcher = _kill_when_running(root, "c1", target["stage"], pid_box, killed)

    summary = run_batch([str(caps["c1"])], root, sets=SETS, until=UNTIL, workers={"cpu": 1}, on_event=on_event)
    watcher.join(5)
    assert killed.get("pid"), "the solve stage of c1 was never seen running"
    row = summary.rows[0]
    assert row["status"] == "done" and row["attempts"] == 2  # retried once, on a fresh worker
    cpu = next(w for w in summary.workers if w["pool"] == "cpu")
    assert len(cpu["pids"]) == 2 and killed["pid"] == cpu["pids"][0]
    ws = root / "c1"
    assert not list(ws.rglob(".tmp-*")) and not (ws / LOCK_NAME).exists()  # nothing half-written left, lock released
    assert main(["verify", str(ws)]) == 0
    ref = reference(base, "c1")  # the same stores as an uninterrupted `vggtface run`
    assert stage_fingerprints(ws) == stage_fingerprints(ref)
    np.testing.assert_array_equal(Workspace(ws).current("solve")["points"], Workspace(ref).current("solve")["points"])

    # with no retries left the capture fails with its sentence, and the batch still ends
    pid_box.clear(), killed.clear()
    watcher = None
    target.update(phase="prepare", stage="template")
    root = tmp_path / "root2"
    summary = run_batch(
        [str(caps["c1"])], root, sets=SETS, until="template", workers={"cpu": 1}, retries=0, on_event=on_event
    )
    watcher.join(5)
    row = summary.rows[0]
    assert killed.get("pid") and row["status"] == "failed" and "was lost 1 times" in row["error"]
    with open(root / "batch.csv", newline="") as fh:
        assert [r["status"] for r in csv.DictReader(fh)] == ["failed"]


def test_a_bom_manifest_duplicates_and_the_end_table(tmp_path):
    from vggtface.batch.captures import dedupe, normalise
    from vggtface.batch.summary import format_table

    (tmp_path / "a").mkdir()
    manifest = "input,name,set\na,,\na,,\na,b,solve.lam=3\n"
    (tmp_path / "m.csv").write_bytes(manifest.encode("utf-8-sig"))  # with a byte-order mark: Excel's "CSV UTF-8"
    caps, notes = dedupe(normalise(read_manifest(tmp_path / "m.csv")))
    assert [(c.name, c.sets) for c in caps] == [("a", []), ("b", ["solve.lam=3"])]  # other settings stay
    assert notes == [
        f"{tmp_path / 'a'} is given twice with the same settings (captures 'a' and 'a-2'): it is computed once, in 'a'."
    ]
    (tmp_path / "latin.csv").write_bytes("input\nd\xe9j\xe0\n".encode("latin-1"))
    with pytest.raises(UserError, match="is not UTF-8 text"):
        read_manifest(tmp_path / "latin.csv")
    rows = [
        {
            "name": "a-capture-name-longer-than-twenty",
            "status": "done",
            "attempts": 1,
            "seconds": 12.34,
            "rmse_px": 0.5,
            "ran": "frames template geometry uv tracks",
            "mesh": "/r/x/mesh.ply",
        },
        {"name": "b", "status": "failed", "attempts": 3, "seconds": 1.0, "error": "it broke."},
    ]
    lines = format_table(rows).splitlines()
    import re

    assert re.split(r"\s{2,}", lines[1]) == [
        "a-capture-name-longer-than-twenty",
        "done",
        "1",
        "12.3",
        "0.500",
        "frames template geometry uv tracks",
        "/r/x/mesh.ply",
    ]
    assert lines[0].index("status") == lines[1].index("done") == lines[2].index("failed")
    assert lines[0].index("mesh / error") == lines[1].index("/r/x/mesh.ply") == lines[2].index("it broke.")
