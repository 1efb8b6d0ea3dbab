"""Start-up of a run that only imports files (frames=folder, geometry=npz, uv=folder): no
torch (nor any model code) is imported, and the geometry store keeps no point map."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from vggtface.artifacts import Workspace
from vggtface.demo import make_synthetic_capture
from vggtface.synth import geometry_observation, load_capture, uv_observation
from vggtface.synth.families import write_official_layout

PROBE = """
import json, sys
from vggtface.cli import main
try:
    code = main(sys.argv[2:])
except SystemExit as exc:
    code = exc.code
json.dump({"code": code, "modules": sorted(sys.modules)}, open(sys.argv[1], "w"))
"""


def _layout(tmp_path: Path) -> Path:
    """The official layout of a 4-view synthetic capture (half-pixel centres, ``vggt_pred.npz``)."""
    cap = load_capture(make_synthetic_capture(tmp_path / "cap", template="procedural", views=4, seed=2, size=160))
    geo = {k: v for k, v in geometry_observation(cap, "none", 0).items() if k in ("depth", "extrinsic", "intrinsic")}
    return write_official_layout(tmp_path / "official", cap, geo, uv_observation(cap, "none", 0), {})


def test_an_import_only_run_never_imports_torch(tmp_path):
    root = _layout(tmp_path)
    ws, report = tmp_path / "ws", tmp_path / "modules.json"
    args = [
        "run",
        str(root),
        "-w",
        str(ws),
        "--set",
        "template=procedural",
        "--set",
        "frames=folder",
        "--set",
        "geometry=npz",
        "--set",
        f"geometry.path={root / 'vggt_pred.npz'}",
        "--set",
        "geometry.pixel_centers=half",
        "--set",
        "uv=folder",
        "--until",
        "mesh",
    ]
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, str(report), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**__import__("os").environ, "VGGTFACE_QUIET": "1", "VGGTFACE_CACHE": str(tmp_path / "cache")},
    )
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(report.read_text())
    assert seen["code"] in (0, None), proc.stdout + proc.stderr
    heavy = {m.split(".")[0] for m in seen["modules"]} & {
        "torch",
        "torchvision",
        "safetensors",
        "huggingface_hub",
        "av",
        "pillow_heif",
        "facer",
    }
    assert not heavy, f"an import-only run imported {sorted(heavy)}"
    w = Workspace(ws)
    assert "mesh.ply" in w.current("mesh").files()
    geometry = w.current("geometry")
    assert geometry.attrs["integrity"]["arrays"]["points"]["derived"] == "unproject_depths"
    assert not (Path(geometry.path) / "points").exists()  # recomputed on read, not stored
    assert geometry.shape("points") == geometry.shape("depth") + (3,)


def test_help_and_plugins_import_no_heavy_package(tmp_path):
    """``vggtface --help`` and ``vggtface plugins`` (which imports every plugin class and asks
    each for its availability) load no heavy package: those are imported inside the functions
    that use them (tests/test_imports_layout.py keeps the project's own modules at module top)."""
    heavy_names = {
        "torch",
        "torchvision",
        "pycolmap",
        "pyceres",
        "cv2",
        "av",
        "scipy",
        "trimesh",
        "pymeshlab",
        "zarr",
        "facer",
        "pillow_heif",
        "safetensors",
    }
    env = {**__import__("os").environ, "VGGTFACE_QUIET": "1", "VGGTFACE_CACHE": str(tmp_path / "cache")}
    for args in (["--help"], ["plugins"]):
        report = tmp_path / "modules.json"
        proc = subprocess.run(
            [sys.executable, "-c", PROBE, str(report), *args], capture_output=True, text=True, timeout=300, env=env
        )
        assert proc.returncode == 0, proc.stderr
        seen = json.loads(report.read_text())
        assert seen["code"] in (0, None), proc.stdout + proc.stderr
        assert "vggtface.cli" in seen["modules"] and ("vggtface.plugins.vggt.plugin" in seen["modules"]) == (
            args == ["plugins"]
        )
        heavy = {m.split(".")[0] for m in seen["modules"]} & heavy_names
        assert not heavy, f"vggtface {' '.join(args)} imported {sorted(heavy)}"
