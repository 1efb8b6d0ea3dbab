"""The photo path with both networks: `vggtface bench models --sizes tiny` runs the tiny VGGT and the tiny
Pixel3DMM recorded from the official code on 4 real photos through every stage to the mesh, and
reports the meaningless geometry of random weights instead of hiding it."""

from __future__ import annotations

import json

import pytest

from tests.helpers import run_cli

pytest.importorskip("timm")  # the models extra; CI fails on this skip (.ci/check_skips.py)


def test_tiny_networks_on_four_real_photos_through_every_stage(shared, tmp_path):
    shared("reference", "pixel3dmm", "pixel3dmm_tiny.ckpt")  # skips (with the reason) without the data
    shared("data", "nersemble_example1")
    out = tmp_path / "rows.json"
    proc = run_cli(
        [
            "bench",
            "models",
            "--sizes",
            "tiny",
            "--views",
            "4",
            "--uv-views",
            "0",
            "--work",
            str(tmp_path / "w"),
            "--set",
            "solve.max_iterations=5",
            "--json",
            str(out),
        ],
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    rows = json.loads(out.read_text())["rows"]
    ran = {r["stage"]: r for r in rows if r["status"] == "ran"}
    assert list(ran) == ["template", "frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh"], rows
    assert "images uint8[4, 550, 550, 3]" in ran["frames"]["outputs"]
    assert "depth float32[4, 518, 518]" in ran["geometry"]["outputs"]
    assert ran["uv"]["outputs"] == "mask float32[4, 512, 512]; uv float32[4, 512, 512, 2]"
    assert "visible bool[4, 5346]" in ran["tracks"]["outputs"] and "vertices float32[" in ran["mesh"]["outputs"]
    assert all(r["peak_rss_mb"] and r["peak_rss_mb"] > 0 for r in ran.values())
    # random weights: the default solve finds no inlier tracks and says so; with its gates open it runs, and warns
    failed = [r for r in rows if r["status"] == "failed"]
    assert [r["stage"] for r in failed] == ["solve"] and "inlier tracks" in failed[0]["error"]
    assert ran["solve"]["relaxed"] and ran["solve"]["warnings"] >= 1 and "degenerate" in ran["solve"]["first_warning"]
    assert "FAILED: Fewer than two views" in proc.stdout and "(relaxed)" in proc.stdout
