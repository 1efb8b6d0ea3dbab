"""The store's choices per array: point maps recomputed on read when they are the depth
unprojected, fast codecs, chunks of about 1 MiB; checksums kept for all of them. A workspace
that cannot be written or read (read-only, a file in its place, a damaged current.json) is one
sentence at the CLI, and nothing complete is lost."""

import json

import numpy as np
import pytest

from tests import toy_plugins as toy
from tests.cli_support import TOYS, clean, kept, toy_workspace
from vggtface.artifacts import ArtifactDamaged, Workspace
from vggtface.cli import main
from vggtface.geometry import look_at, unproject_depths
from vggtface.plugin import Result


def _geometry(v=3, h=20, w=24, seed=0):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(1.0, 2.0, size=(v, h, w)).astype(np.float32)
    k = np.tile(np.array([[30.0, 0.0, w / 2], [0.0, 30.0, h / 2], [0.0, 0.0, 1.0]], np.float32), (v, 1, 1))
    ext = np.stack([look_at(rng.normal(size=3) * 3, np.zeros(3)) for _ in range(v)]).astype(np.float32)
    return {
        "depth": depth,
        "depth_conf": np.ones_like(depth),
        "extrinsic": ext,
        "intrinsic": k,
        "points": unproject_depths(depth, k, ext),
    }


def _store(tmp_path, stage, arrays, fp="f0"):
    ws = Workspace(tmp_path / "ws")
    with ws.begin(stage, fp, {"stage": stage}) as pending:
        pending.write(Result(arrays=arrays), {})
        pending.commit()
    return ws, ws.open(stage, fp)


def _chunk_files(art, name):
    from pathlib import Path

    return [p for p in (Path(art.path) / name).rglob("*") if p.is_file() and p.name != "zarr.json"]


def test_points_that_are_the_unprojected_depth_are_recomputed_on_read(tmp_path):
    arrays = _geometry()
    ws, art = _store(tmp_path, "geometry", arrays)
    assert not (tmp_path / "ws" / "geometry" / "f0.zarr" / "points").exists()  # nothing stored
    rec = art.attrs["integrity"]["arrays"]["points"]
    assert (
        rec["derived"] == "unproject_depths"
        and rec["from"] == ["depth", "intrinsic", "extrinsic"]
        and rec["max_deviation"] == 0.0
    )
    assert "points" in art.names() and "points" in art and art.shape("points") == (3, 20, 24, 3)
    np.testing.assert_array_equal(art["points"], arrays["points"])  # bit-identical
    np.testing.assert_array_equal(art.array("points")[1], arrays["points"][1])
    assert art.verify() == [] and art.quick_check() is None


def test_points_within_round_off_are_recomputed_those_beyond_are_stored(tmp_path):
    arrays = _geometry()
    ulp = arrays.copy()
    ulp["points"] = np.nextafter(arrays["points"], np.float32(np.inf))  # one ulp off everywhere (the oracle's case)
    _, art = _store(tmp_path / "a", "geometry", ulp)
    assert art.attrs["integrity"]["arrays"]["points"]["max_deviation"] > 0
    np.testing.assert_array_equal(art["points"], arrays["points"])  # readers get the recomputation
    head = arrays.copy()
    head["points"] = arrays["points"] + np.float32(1e-3)  # a point head's own map
    _, art = _store(tmp_path / "b", "geometry", head)
    assert "derived" not in art.attrs["integrity"]["arrays"]["points"] and len(_chunk_files(art, "points")) == 1
    np.testing.assert_array_equal(art["points"], head["points"])
    _, art = _store(
        tmp_path / "c",
        "tracks",
        {
            "points": arrays["points"],
            "depth": arrays["depth"],
            "intrinsic": arrays["intrinsic"],
            "extrinsic": arrays["extrinsic"],
        },
    )
    assert len(_chunk_files(art, "points")) >= 1  # only the geometry stage's points have the rule


def test_recomputed_points_that_miss_their_checksum_are_damage(tmp_path):
    ws, art = _store(tmp_path, "geometry", _geometry())
    rec = json.loads((tmp_path / "ws/geometry/f0.zarr/zarr.json").read_text())
    rec["attributes"]["integrity"]["arrays"]["points"]["crc32c"] = "crc32c:00000000"
    (tmp_path / "ws/geometry/f0.zarr/zarr.json").write_text(json.dumps(rec))
    art = ws.open("geometry", "f0")
    with pytest.raises(
        ArtifactDamaged,
        match="array 'points' \\(recomputed from depth, intrinsic, extrinsic\\) does not match its checksum",
    ):
        art["points"]
    assert any("points" in p for p in art.verify())


def test_points_a_plugin_claims_are_its_depth_unprojected_are_not_recomputed_at_write(tmp_path, monkeypatch):
    from vggtface import artifacts

    arrays = _geometry()
    rule = artifacts.DERIVED["geometry"]["points"]
    monkeypatch.setitem(
        artifacts.DERIVED["geometry"], "points", (rule[0], lambda *a: pytest.fail("recomputed at write"))
    )
    ws = Workspace(tmp_path / "ws")
    with ws.begin("geometry", "f0", {"stage": "geometry"}) as pending:
        pending.write(Result(arrays=arrays, derived=("points",)), {})
        pending.commit()
    monkeypatch.setitem(artifacts.DERIVED["geometry"], "points", rule)
    art = ws.open("geometry", "f0")
    assert art.recomputed("points") and not art.recomputed("depth")
    assert not (tmp_path / "ws" / "geometry" / "f0.zarr" / "points").exists()
    np.testing.assert_array_equal(art["points"], arrays["points"])
    # a false claim is caught on read, never silently served
    wrong = dict(arrays, points=arrays["points"] + np.float32(1e-3))
    with ws.begin("geometry", "f1", {"stage": "geometry"}) as pending:
        pending.write(Result(arrays=wrong, derived=("points",)), {})
        pending.commit()
    with pytest.raises(ArtifactDamaged, match="does not match its checksum"):
        ws.open("geometry", "f1")["points"]


def test_chunks_of_about_a_mebibyte_and_blosc_for_floats(tmp_path):
    rng = np.random.default_rng(1)
    arrays = {
        "texture": rng.integers(0, 255, size=(2048, 2048, 3), dtype=np.uint8),  # 6 KB rows
        "uv": rng.random((4, 300, 300, 2), dtype=np.float32),  # 720 KB per view
        "small": rng.random((16, 500, 2), dtype=np.float32),
    }
    _, art = _store(tmp_path, "uv", arrays)
    assert len(_chunk_files(art, "texture")) == 13  # 170 rows a chunk, not 2048 chunk files
    assert len(_chunk_files(art, "uv")) == 4 and len(_chunk_files(art, "small")) == 1

    def codecs(name):
        meta = json.loads((tmp_path / "ws/uv/f0.zarr" / name / "zarr.json").read_text())
        return [c["name"] for c in meta["codecs"]]

    assert codecs("uv") == ["bytes", "blosc"] and codecs("texture") == ["bytes", "zstd"]
    for name, value in arrays.items():
        np.testing.assert_array_equal(art[name], value)
    assert art.verify() == []


@pytest.fixture
def done(capsys, tmp_path):
    """A workspace with template, frames and geometry complete (toy plugins); returns its path."""
    return toy_workspace(capsys, tmp_path)


def test_read_only_workspace(capsys, done, monkeypatch):
    from vggtface.artifacts import Workspace as W

    def read_only(self, path, me):
        raise PermissionError(13, "Permission denied", path)

    monkeypatch.setattr(W, "_acquire", read_only)
    capsys.readouterr()
    assert main(["run", str(done.parent), "-w", str(done), "--until", "geometry"]) == 0  # fully cached: only reads
    assert capsys.readouterr().out.count("cached") == 3
    clean(
        capsys,
        ["run", str(done.parent), "-w", str(done), "--until", "geometry", "--set", "geometry.depth=2"],
        "is not writable",
    )
    assert kept(done)


def test_workspace_path_that_is_a_file_or_lies_under_one(capsys, tmp_path):
    toy.register_all()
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
    assert (
        main(["run", str(done.parent), "-w", str(done), "--until", "geometry"]) == 0
    )  # a run rewrites both from the cache
    assert " s " not in capsys.readouterr().out and kept(done)  # nothing ran (no seconds column)
    assert (
        json.loads((done / "geometry" / "current.json").read_text())["fingerprint"]
        == Workspace(done).current("geometry").fingerprint
    )
