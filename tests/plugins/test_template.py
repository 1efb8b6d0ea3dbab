"""Template plugins: subdivision, region derivation, flame-face file resolution and download."""

from __future__ import annotations

import hashlib
import http.server
import json
import shutil
import threading
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from tests.cli_support import closed_port
from vggtface.identity import file_sha256
from vggtface.errors import UserError
from vggtface.plugins.template import download
from vggtface.plugins.template.flame_face import FlameFaceParams, FlameFaceTemplate
from vggtface.plugins.template.procedural import ProceduralParams, ProceduralTemplate, face_surface
from vggtface.plugins.template.regions import boundary_loops, derive_regions, k_ring
from vggtface.plugins.template.subdivide import subdivide
from vggtface.stages.template import CONTRACT

FLAME = ("data", "flame_face")


def _regions(result) -> dict[str, np.ndarray]:
    return {k.split("/", 1)[1]: v for k, v in result.arrays.items() if k.startswith("regions/")}


def _euler(faces: np.ndarray, n: int) -> int:
    e = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    return n - len(e) + len(faces)


@pytest.fixture
def official_dir(shared, tmp_path) -> Path:
    """The shared FLAME face files under the official asset names (in a temp dir)."""
    src = shared(*FLAME)
    d = tmp_path / "assets"
    d.mkdir()
    shutil.copy(src / "flame_face_template.ply", d / "flame_template.ply")
    shutil.copy(src / "flame_face_template_uvs.npy", d / "flame_template_uvs.npy")
    return d


@pytest.fixture
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv("VGGTFACE_TEMPLATE", raising=False)
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "default-cache"))


class _Server:
    def __init__(self, root: Path):
        handler = partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
        handler.log_message = lambda *a, **k: None
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
        self.thread.start()

    def close(self):
        if self.thread.is_alive():
            self.httpd.shutdown()
            self.httpd.server_close()


@pytest.fixture
def serve():
    servers = []

    def start(root: Path) -> _Server:
        s = _Server(root)
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.close()


# --- subdivision -------------------------------------------------------------------------


def test_subdivide_triangle_midpoints_order_and_orientation():
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0]], dtype=np.float64)
    uv = np.array([[0, 0], [1, 0], [0, 1]], dtype=np.float64)
    f = np.array([[0, 1, 2]])
    sv, sf, (suv,), hist = subdivide(v, f, (uv,), 1)
    assert sv.shape == (6, 3) and sf.shape == (4, 3)
    np.testing.assert_array_equal(sv[:3], v)
    # new vertices in lexicographic edge order: (0,1), (0,2), (1,2)
    np.testing.assert_array_equal(hist[0], [[0, 1], [0, 2], [1, 2]])
    np.testing.assert_allclose(sv[3:], [[1, 0, 0], [0, 1, 0], [1, 1, 0]])
    np.testing.assert_allclose(suv[3:], [[0.5, 0], [0, 0.5], [0.5, 0.5]])
    n = np.cross(sv[sf[:, 1]] - sv[sf[:, 0]], sv[sf[:, 2]] - sv[sf[:, 0]])
    assert np.all(n[:, 2] > 0)  # every child keeps the parent's counter-clockwise orientation
    assert np.isclose(np.abs(n[:, 2]).sum() / 2, 2.0)  # area preserved


# --- flame-face --------------------------------------------------------------------------


def test_flame_face_json_regions_match_derived(shared, no_env):
    d = shared(*FLAME)
    plugin = FlameFaceTemplate()
    res = plugin.run({}, FlameFaceParams(path=str(d / "flame_face_template.ply")))
    CONTRACT.validate(res, {}, "flame-face")
    v, f, uv = res.arrays["vertices"], res.arrays["faces"], res.arrays["uvs"]
    assert v.shape == (5346, 3) and f.shape == (10400, 3) and uv.shape == (5346, 2)
    assert v.dtype == np.float32 and f.dtype == np.int32 and uv.dtype == np.float32
    base = np.load(d / "flame_face_template_uvs.npy")
    np.testing.assert_allclose(uv[:1372], base, atol=1e-6)  # original vertices first
    assert res.attrs["regions_source"].endswith("flame_face_regions.json")
    js = _regions(res)
    ref = json.loads((d / "flame_face_regions.json").read_text())
    np.testing.assert_array_equal(js["mouth_interior"], sorted(ref["mouth_indices_refine"]))
    np.testing.assert_array_equal(js["mouth_inner"], sorted(ref["mouth_inner_indices_refine"]))
    assert len(js["eyes"]) == 120 and len(js["boundary"]) == 112

    der = _regions(plugin.run({}, FlameFaceParams(path=str(d), regions="derived")))
    for name in ("mouth_interior", "left_eye", "right_eye", "eyes", "boundary"):
        np.testing.assert_array_equal(der[name], js[name], err_msg=name)
    # one base ring = two rings after a pass: the reference's *_refine lists are reproduced
    np.testing.assert_array_equal(der["mouth_inner"], js["mouth_inner"])
    np.testing.assert_array_equal(der["mouth_inner_inner"], js["mouth_inner_inner"])


def test_flame_face_base_mesh_rings_and_loops(shared, no_env):
    d = shared(*FLAME)
    ref = json.loads((d / "flame_face_regions.json").read_text())
    res = FlameFaceTemplate().run({}, FlameFaceParams(path=str(d), subdivision=0, regions="derived", region_rings=1))
    r = _regions(res)
    assert res.arrays["vertices"].shape == (1372, 3)
    np.testing.assert_array_equal(r["mouth_interior"], sorted(ref["mouth_inner_indices"]))  # 1-ring
    loops = boundary_loops(res.arrays["faces"], 1372)
    assert sorted(len(x) for x in loops) == [30, 30, 32, 56]
    assert _euler(res.arrays["faces"], 1372) == -2  # a disc with three holes
    # left/right follow the json's naming
    r0 = _regions(FlameFaceTemplate().run({}, FlameFaceParams(path=str(d), subdivision=0, regions="derived")))
    np.testing.assert_array_equal(r0["left_eye"], sorted(ref["left_eye_indices"]))
    np.testing.assert_array_equal(r0["right_eye"], sorted(ref["right_eye_indices"]))


def test_flame_face_resources_are_the_pinned_checksums(shared, no_env):
    d = shared(*FLAME)
    res = FlameFaceTemplate().resources(FlameFaceParams(path=str(d), regions="derived"))
    assert res == {
        "ply": "sha256:" + download.ASSETS["flame_template.ply"],
        "uvs": "sha256:" + download.ASSETS["flame_template_uvs.npy"],
    }


def test_flame_face_env_var_directory_and_file(official_dir, monkeypatch, tmp_path):
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("VGGTFACE_TEMPLATE", str(official_dir))
    p = FlameFaceParams(subdivision=0)
    res = FlameFaceTemplate().run({}, p)
    assert res.attrs["source"] == "$VGGTFACE_TEMPLATE" and res.arrays["vertices"].shape == (1372, 3)
    assert res.attrs["regions_source"] == "derived"
    monkeypatch.setenv("VGGTFACE_TEMPLATE", str(official_dir / "flame_template.ply"))
    assert FlameFaceTemplate().run({}, p).arrays["faces"].shape == (2600, 3)
    monkeypatch.setenv("VGGTFACE_TEMPLATE", str(tmp_path / "nowhere"))
    with pytest.raises(UserError, match=r"VGGTFACE_TEMPLATE .*does not exist"):
        FlameFaceTemplate().run({}, p)
    assert "does not exist" in FlameFaceTemplate().availability(p)


def test_flame_face_download_verified_and_cached(official_dir, no_env, serve, tmp_path):
    server = serve(official_dir)
    cache = tmp_path / "cache"
    p = FlameFaceParams(cache_dir=str(cache), base_url=server.url, subdivision=0)
    assert FlameFaceTemplate().availability(p) is None
    res = FlameFaceTemplate().run({}, p)
    assert res.attrs["source"] == "download" and res.arrays["vertices"].shape == (1372, 3)
    assert sorted(x.name for x in cache.iterdir()) == ["flame_template.ply", "flame_template_uvs.npy"]
    assert file_sha256(cache / "flame_template.ply") == download.ASSETS["flame_template.ply"]
    server.close()  # the cache is used without the network
    res2 = FlameFaceTemplate().run({}, p)
    np.testing.assert_array_equal(res2.arrays["vertices"], res.arrays["vertices"])


def test_flame_face_download_wrong_checksum_rejected(no_env, serve, tmp_path):
    src = tmp_path / "bad"
    src.mkdir()
    (src / "flame_template.ply").write_bytes(b"not the template")
    (src / "flame_template_uvs.npy").write_bytes(b"nor this")
    server = serve(src)
    cache = tmp_path / "cache"
    with pytest.raises(UserError, match=r"sha256 .* expected 266aa6c8.*nothing was cached"):
        FlameFaceTemplate().run({}, FlameFaceParams(cache_dir=str(cache), base_url=server.url))
    assert not cache.exists() or list(cache.iterdir()) == []


def test_fetch_file_http_and_file_url(serve, tmp_path):
    data = b"0123456789" * 1000
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.bin").write_bytes(data)
    sha = hashlib.sha256(data).hexdigest()
    server = serve(src)
    got = download.fetch_file(f"{server.url}/a.bin", sha, tmp_path / "c1" / "a.bin")
    assert got.read_bytes() == data
    got2 = download.fetch_file((src / "a.bin").as_uri(), sha, tmp_path / "c2" / "a.bin")
    assert got2.read_bytes() == data
    with pytest.raises(UserError, match="expected 00"):
        download.fetch_file((src / "a.bin").as_uri(), "00" * 32, tmp_path / "c3" / "a.bin")
    assert list((tmp_path / "c3").iterdir()) == []
    with pytest.raises(UserError, match="Could not download"):
        download.fetch_file(f"{server.url}/missing.bin", sha, tmp_path / "c4" / "a.bin")


def test_flame_face_no_source_gives_one_clear_error(no_env):
    p = FlameFaceParams(download=False)
    with pytest.raises(UserError, match=r"set template.path or \$VGGTFACE_TEMPLATE"):
        FlameFaceTemplate().run({}, p)
    assert "VGGTFACE_TEMPLATE" in FlameFaceTemplate().availability(p)


def test_flame_face_rejects_pickles_and_bad_uvs(official_dir, no_env, tmp_path):
    pkl = tmp_path / "boundary_indices.pkl"
    pkl.write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(UserError, match="pickle"):
        FlameFaceTemplate().run({}, FlameFaceParams(path=str(official_dir), regions=str(pkl)))
    bad = tmp_path / "bad_uvs.npy"
    np.save(bad, np.zeros((10, 2)))
    with pytest.raises(UserError, match=r"shape \[10, 2\], expected \[1372, 2\]"):
        FlameFaceTemplate().run({}, FlameFaceParams(path=str(official_dir), uvs=str(bad)))
    obj = tmp_path / "obj_uvs.npy"
    np.save(obj, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(UserError, match="plain .npy"):
        FlameFaceTemplate().run({}, FlameFaceParams(path=str(official_dir), uvs=str(obj)))
    oob = tmp_path / "r.json"
    oob.write_text(json.dumps({"mouth_indices": [0, 99999]}))
    with pytest.raises(UserError, match="outside the template"):
        FlameFaceTemplate().run({}, FlameFaceParams(path=str(official_dir), regions=str(oob)))


# --- procedural --------------------------------------------------------------------------


def test_procedural_surface_is_a_face_like_disc_with_three_holes():
    v, f, uv = face_surface()
    loops = boundary_loops(f, len(v))
    assert len(loops) == 4 and _euler(f, len(v)) == -2
    np.testing.assert_allclose(np.ptp(v[:, 0]), 0.15, rtol=1e-3)
    assert np.all((uv >= 0) & (uv <= 1))
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(n[:, 2] > 0)  # a height field facing +z


def test_procedural_plugin_regions_and_determinism():
    a = ProceduralTemplate().run({}, ProceduralParams())
    b = ProceduralTemplate().run({}, ProceduralParams())
    CONTRACT.validate(a, {}, "procedural")
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k])
    v = a.arrays["vertices"]
    assert 3000 <= len(v) <= 6000
    r = _regions(a)
    left, right, mouth = (v[r[k]].mean(0) for k in ("left_eye", "right_eye", "mouth_interior"))
    assert left[0] > 0.02 and right[0] < -0.02  # +x is the subject's left
    assert mouth[1] < left[1] - 0.05 and abs(mouth[0]) < 1e-3
    assert np.all(np.isin(r["mouth_interior"], r["mouth_inner"]))
    assert not np.any(np.isin(r["mouth_interior"], r["eyes"]))
    assert a.attrs["front"][2] > 0.99 and a.attrs["up"][1] > 0.99
    wider = ProceduralTemplate().run({}, ProceduralParams(width=0.3, subdivision=0))
    np.testing.assert_allclose(np.ptp(wider.arrays["vertices"][:, 0]), 0.3, rtol=1e-3)


def test_k_ring_grows_by_edges():
    # a strip of squares 0-1-2-3 / 4-5-6-7
    f = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6]])
    np.testing.assert_array_equal(k_ring(f, [0], 0, 8), [0])
    np.testing.assert_array_equal(k_ring(f, [0], 1, 8), [0, 1, 4, 5])
    np.testing.assert_array_equal(k_ring(f, [0], 2, 8), [0, 1, 2, 4, 5, 6])
    assert derive_regions(np.zeros((8, 3)), f).keys() >= {"boundary"}


def test_flame_face_loads_any_ply_with_uvs_and_derives_regions(no_env, tmp_path):
    from vggtface.plyio import ply_bytes

    v, f, uv = face_surface()
    (tmp_path / "my_face.ply").write_bytes(ply_bytes(v, f))
    np.save(tmp_path / "my_face_uvs.npy", uv)
    p = FlameFaceParams(path=str(tmp_path / "my_face.ply"), scale=2.0)
    res = FlameFaceTemplate().run({}, p)
    CONTRACT.validate(res, {}, "flame-face")
    n_edges = len(np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0))
    assert res.arrays["vertices"].shape == (len(v) + n_edges, 3)
    np.testing.assert_allclose(res.arrays["vertices"][: len(v)], 2.0 * v, rtol=1e-6)
    assert res.attrs["regions_source"] == "derived"
    ref = _regions(ProceduralTemplate().run({}, ProceduralParams()))
    for name in ("mouth_interior", "eyes", "boundary"):
        np.testing.assert_array_equal(_regions(res)[name], ref[name])
    digest = FlameFaceTemplate().resources(p)
    assert digest["ply"] == "sha256:" + hashlib.sha256((tmp_path / "my_face.ply").read_bytes()).hexdigest()


def test_template_download_is_announced_and_fails_at_once_without_network(tmp_path):
    plugin = FlameFaceTemplate()
    down = FlameFaceParams(cache_dir=str(tmp_path / "cache"), base_url=f"http://127.0.0.1:{closed_port()}/assets")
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
        assert note.startswith("template files not cached; will download flame_template.ply, flame_template_uvs.npy "
            "from http://127.0.0.1:")
    finally:
        httpd.shutdown()
        httpd.server_close()
