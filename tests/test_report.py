"""The texture stage's files, the explaining overlays (`inspect WS solve --export`) and the HTML
report (`vggtface report`) opened in headless Chromium, on one small demo workspace (issue 12)."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import struct
import subprocess
import sys

from pathlib import Path

import numpy as np
import pytest

from vggtface.artifacts import Workspace
from vggtface.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A 4-view demo on a coarse procedural template with a 256^2 texture (a few seconds)."""
    root = tmp_path_factory.mktemp("demo")
    mp = pytest.MonkeyPatch()
    mp.setattr(sys, "stdout", io.StringIO())
    try:
        code = main(["demo", str(root), "--views", "4", "--set", "template.spacing=0.01", "--set", "texture.size=256"])
    finally:
        mp.undo()
    assert code == 0
    return root


def _png(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def test_texture_stage_writes_obj_mtl_png_and_a_glb_that_loads(demo):
    import trimesh

    ws = Workspace(demo / "workspace")
    tex, mesh = ws.current("texture"), ws.current("mesh")
    assert tex.attrs["plugin"] == "bake" and tex["texture"].shape == (256, 256, 3)
    q = mesh.attrs["quality"]  # the mesh stage's quality report (pymeshlab)
    assert q["faces"] == len(mesh["faces"]) and q["non_manifold_edges"] == 0 and q["self_intersecting_faces"] == 0
    assert set(tex.files()) >= {"texture.png", "mesh.obj", "mesh.mtl", "mesh.glb"}
    assert np.array_equal(_png(tex.read_file("texture.png")), tex["texture"])
    assert 0.5 < tex.attrs["seen_share"] <= 1.0 and tex.attrs["seen_share"] + tex.attrs[
        "filled_share"
    ] == pytest.approx(1.0)
    assert "map_Kd texture.png" in tex.read_file("mesh.mtl").decode()
    # OBJ: vt = (u, 1 - v) of the mesh's UVs (OBJ's v grows upwards, the texture's rows downwards)
    obj_lines = tex.read_file("mesh.obj").decode().splitlines()
    vt = np.array([list(map(float, ln.split()[1:])) for ln in obj_lines if ln.startswith("vt ")])
    uvs = mesh["uvs"]
    np.testing.assert_allclose(vt, np.stack([uvs[:, 0], 1 - uvs[:, 1]], 1), atol=1e-6)
    # GLB: header, JSON chunk, BIN chunk, the PNG embedded byte for byte
    glb = tex.read_file("mesh.glb")
    magic, version, total = struct.unpack("<4sII", glb[:12])
    assert (magic, version, total) == (b"glTF", 2, len(glb))
    jlen, jtype = struct.unpack("<I4s", glb[12:20])
    doc = json.loads(glb[20 : 20 + jlen])
    blen, btype = struct.unpack("<I4s", glb[20 + jlen : 28 + jlen])
    binary = glb[28 + jlen : 28 + jlen + blen]
    assert jtype == b"JSON" and btype == b"BIN\x00" and blen == doc["buffers"][0]["byteLength"]
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    assert binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]] == tex.read_file("texture.png")
    prim = doc["meshes"][0]["primitives"][0]
    assert doc["accessors"][prim["attributes"]["POSITION"]]["count"] == len(mesh["vertices"])
    assert doc["accessors"][prim["indices"]]["count"] == 3 * len(mesh["faces"])
    loaded = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh")
    assert len(loaded.faces) == len(mesh["faces"]) and loaded.visual.material.baseColorTexture.size == (256, 256)
    # mesh.glb holds mesh.ply's vertices, in its frame (the template's: y up, the face towards +z, as glTF)
    ply = trimesh.load(io.BytesIO(mesh.read_file("mesh.ply")), file_type="ply", process=False)
    same = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False)
    assert mesh.attrs["frame"] == "template" and len(same.vertices) == len(ply.vertices)
    np.testing.assert_allclose(same.vertices, ply.vertices, atol=1e-6)  # the same points, in the same order
    np.testing.assert_array_equal(same.faces, ply.faces)


GLTF_VALIDATOR = Path(
    os.environ.get(
        "VGGTFACE_GLTF_VALIDATOR", Path.home() / ".cache" / "vggtface-ci-node" / "node_modules" / "gltf-validator"
    )
)
"""The Khronos glTF validator (npm package gltf-validator); .ci/run installs it there."""


def test_glb_passes_the_khronos_gltf_validator(demo, tmp_path):
    """The GLB is valid glTF 2.0 by the reference validator (what Blender's and three.js's
    loaders implement): no error, no warning."""
    node = shutil.which("node")
    if node is None or not GLTF_VALIDATOR.is_dir():
        pytest.skip("needs node and the npm package gltf-validator (.ci/run installs both)")
    glb = tmp_path / "mesh.glb"
    glb.write_bytes(Workspace(demo / "workspace").current("texture").read_file("mesh.glb"))
    script = (
        "const v = require(process.argv[1]); const fs = require('fs');"
        "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2]))).then(r => console.log(JSON.stringify(r)));"
    )
    out = subprocess.run(
        [node, "-e", script, str(GLTF_VALIDATOR), str(glb)], capture_output=True, text=True, timeout=120
    )
    report = json.loads(out.stdout)
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, report["issues"]["messages"][:5]
    assert report["info"]["version"] == "2.0" and report["info"]["totalVertexCount"] == len(
        Workspace(demo / "workspace").current("mesh")["vertices"]
    )


def test_texture_stage_is_cached_and_swappable(demo, capsys):
    ws_dir = str(demo / "workspace")
    assert main(["stage", "run", "texture", "-w", ws_dir, "--set", "size=256"]) == 0
    assert "cached" in capsys.readouterr().out
    assert main(["stage", "run", "texture", "-w", ws_dir, "--set", "size=128"]) == 0
    ws = Workspace(ws_dir)
    assert ws.current("texture")["texture"].shape == (128, 128, 3) and len(ws.runs("texture")) == 2
    assert main(["stage", "run", "texture", "-w", ws_dir, "--set", "size=256"]) == 0
    assert "cached" in capsys.readouterr().out and ws.current("texture")["texture"].shape == (256, 256, 3)


def test_inspect_solve_export_explains_the_solve(demo, tmp_path, capsys):
    ws_dir = str(demo / "workspace")
    out = tmp_path / "x"
    gt = demo / "capture" / "ground_truth.ply"
    assert main(["inspect", ws_dir, "solve", "--export", str(out), "--gt", str(gt)]) == 0
    ws = Workspace(ws_dir)
    solve, tracks = ws.current("solve"), ws.current("tracks")
    v = solve.shape("extrinsic")[0]
    from PIL import Image

    overlays = sorted((out / "solve").glob("overlay_[0-9]*.png"))
    assert len(overlays) == v
    img = np.asarray(Image.open(overlays[0]).convert("RGB")).astype(int)
    _, h, w = ws.current("geometry").shape("depth")
    up = img.shape[1] // w
    assert img.shape[:2] == (h * up, w * up) and up >= 1
    kept = tracks["visible"][0] & solve["inliers"][0]
    rejected = tracks["visible"][0] & ~solve["inliers"][0]
    green = (np.abs(img - [40, 220, 60]).sum(-1) < 40).sum()
    red = (np.abs(img - [235, 40, 40]).sum(-1) < 40).sum()
    assert kept.sum() > 0 and green > 20
    assert (red > 20) == (rejected.sum() > 0)
    # the legend (top left, dark box) names both kinds
    assert img[4:40, 4:100].mean() < img.mean()
    for name in ("confidence.png", "error_mm.png"):
        r = np.asarray(Image.open(out / "solve" / name).convert("RGB"))
        assert r.shape[1] > 3 * r.shape[0]  # three angles and a colour bar
        assert (r.reshape(-1, 3) != 255).any(1).mean() > 0.1  # the mesh covers the background
    # a ground truth with another vertex count: one sentence, exit 2
    bad = tmp_path / "bad.ply"
    import trimesh

    trimesh.Trimesh(np.random.rand(10, 3), [[0, 1, 2]], process=False).export(bad)
    assert main(["inspect", ws_dir, "solve", "--export", str(tmp_path / "y"), "--gt", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("Error: ") and "10 vertices" in err and len(err.splitlines()) == 1


def test_geometry_export_colours_depth_over_the_face(demo, tmp_path):
    from PIL import Image

    from vggtface.export import export

    ws = Workspace(demo / "workspace")
    export(ws, tmp_path, stages=["geometry"])
    img = np.asarray(Image.open(tmp_path / "geometry" / "depth_face_00.png").convert("RGB"))
    _, h, w = ws.current("geometry").shape("depth")
    assert img.shape[0] == h and img.shape[1] > w  # the colour bar on the right
    face = img[:, :w]
    # the face spans the colour map: darkest and brightest viridis ends both occur on it
    lum = face.astype(int).sum(-1)
    assert (np.abs(face.astype(int) - [0x44, 0x01, 0x54]).sum(-1) < 60).sum() > 10
    assert (np.abs(face.astype(int) - [0xFD, 0xE7, 0x25]).sum(-1) < 60).sum() > 10
    assert lum.max() > 400


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def test_report_opens_in_headless_chromium_with_every_image(demo, tmp_path):
    browser = _chromium()
    if browser is None:
        pytest.skip(
            "chromium not installed (apt-get install chromium; .ci/run installs it): the report's browser test needs it"
        )
    ws_dir = str(demo / "workspace")
    page = tmp_path / "report.html"
    assert main(["report", ws_dir, "-o", str(page), "--gt", str(demo / "capture" / "ground_truth.ply")]) == 0
    text = page.read_text()
    assert not re.search(r'(src|href)\s*=\s*"(https?:|//)', text)  # nothing to fetch: every image is a data URI
    assert text.count('src="data:image/') >= 6
    flags = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1200,3000"]
    dom = subprocess.run(flags + ["--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120).stdout
    body = re.search(r"<body([^>]*)>", dom)
    assert body is not None, dom[:500]
    ok = int(re.search(r'data-images-ok="(\d+)"', body.group(1)).group(1))
    broken = int(re.search(r'data-images-broken="(\d+)"', body.group(1)).group(1))
    assert broken == 0 and ok >= 6  # confidence, error, overlay sheet, worst view, depth sheet, texture
    from vggtface.report import SECTIONS

    for section in SECTIONS:
        assert f'id="{section}"' in dom
    assert "<svg" in dom and "polyline" in dom  # the convergence plot
    shot = tmp_path / "shot.png"
    subprocess.run(flags + [f"--screenshot={shot}", page.as_uri()], capture_output=True, timeout=120)
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[:2] == (3000, 1200)
    assert (img.reshape(-1, 3) != 255).any(1).mean() > 0.05  # rendered content, not a blank page


def test_report_of_an_empty_workspace_is_a_user_error(tmp_path, capsys):
    (tmp_path / "ws").mkdir()
    code = main(["report", str(tmp_path / "ws")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("Error: ") and len(err.splitlines()) == 1
    assert not (tmp_path / "ws" / "report.html").exists()
