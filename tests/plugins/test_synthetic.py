"""geometry=oracle and uv=oracle: capture lookup, contract-shaped output, resources, errors; the
template check against the capture's recorded identity and the template they suggest."""

from __future__ import annotations

import hashlib
import json
from importlib.metadata import entry_points
from types import SimpleNamespace

import numpy as np
import pytest
from pydantic import ValidationError

from tests.cli_support import clean, synth_capture
from vggtface.artifacts import Workspace
from vggtface.cli import main
from vggtface.errors import UserError
from vggtface.plugin import Params, Plugin
from vggtface.plugins.synthetic.oracle import OracleGeometry, OracleUV
from vggtface.synth import make_capture, write_capture
from vggtface.synth.shapes import half_ellipsoid


class FakeArtifact:
    """Minimal stand-in for a frames artifact (attrs + shape)."""

    def __init__(self, views: int, size: int, attrs: dict):
        self.attrs = attrs
        self._shape = (views, size, size, 3)

    def shape(self, name: str):
        return self._shape

    def __contains__(self, name):
        return name == "images"


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    v, f, uv = half_ellipsoid(rows=13, cols=11)
    out = tmp_path_factory.mktemp("oracle") / "capture"
    write_capture(make_capture(v, f, uv, views=4, size=96, uv_size=90, seed=2), out)
    return out


def test_entry_points_name_the_oracles():
    geo = {e.name: e for e in entry_points(group="vggtface.geometry")}
    uv = {e.name: e for e in entry_points(group="vggtface.uv")}
    assert geo["oracle"].load() is OracleGeometry and uv["oracle"].load() is OracleUV
    assert OracleGeometry.stage == "geometry" and OracleUV.stage == "uv"


def test_run_reads_the_frames_input_folder(folder):
    from vggtface.stages.geometry import CONTRACT as GEOMETRY
    from vggtface.stages.uv import CONTRACT as UV

    inputs = {"frames": FakeArtifact(4, 96, {"input": str(folder)})}
    with np.load(folder / "synthetic.npz") as npz:  # the ground truth, read without the product's loader
        gt = {k: npz[k] for k in ("extrinsic", "intrinsic", "depth", "mask", "uv", "coverage")}
    plugin = OracleGeometry()
    exact = plugin.run(inputs, plugin.Params(level="none"))
    GEOMETRY.validate(exact, inputs, "oracle")
    unit = exact.attrs["metres_per_unit"]
    assert unit > 0
    # level none: the true cameras in the frame of view 0 (translations in backbone units), the true depth
    world0 = np.linalg.inv(np.vstack([gt["extrinsic"][0], [0, 0, 0, 1]]))
    for i in range(4):
        rel = (np.vstack([gt["extrinsic"][i], [0, 0, 0, 1]]) @ world0)[:3]
        np.testing.assert_allclose(exact.arrays["extrinsic"][i][:, :3], rel[:, :3], atol=1e-6)
        np.testing.assert_allclose(exact.arrays["extrinsic"][i][:, 3], rel[:, 3] / unit, atol=1e-6)
    np.testing.assert_allclose(exact.arrays["intrinsic"], gt["intrinsic"], rtol=1e-6)
    np.testing.assert_allclose(exact.arrays["depth"][gt["mask"]], gt["depth"][gt["mask"]] / unit, rtol=1e-5)

    res = plugin.run(inputs, plugin.Params(level="low", seed=3))
    GEOMETRY.validate(res, inputs, "oracle")
    assert res.attrs["level"] == "low"
    focal = res.arrays["intrinsic"][:, 0, 0] / exact.arrays["intrinsic"][:, 0, 0]
    assert np.all(np.abs(focal - 1) > 1e-4) and np.all(np.abs(focal - 1) < 0.03)  # VGGT-like focal errors
    for i in range(1, 4):
        r = res.arrays["extrinsic"][i][:, :3] @ exact.arrays["extrinsic"][i][:, :3].T
        angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
        assert 1e-3 < angle < 2.0
    again = plugin.run(inputs, plugin.Params(level="low", seed=3))
    other = plugin.run(inputs, plugin.Params(level="low", seed=4))
    assert all(np.array_equal(res.arrays[k], again.arrays[k]) for k in res.arrays)  # seeded
    assert not np.array_equal(res.arrays["extrinsic"], other.arrays["extrinsic"])

    uvp = OracleUV()
    cov = gt["coverage"]
    none = uvp.run(inputs, uvp.Params(level="none"))
    np.testing.assert_array_equal(none.arrays["uv"][cov], gt["uv"][cov])
    np.testing.assert_array_equal(none.arrays["mask"] > 0.5, cov)
    ures = uvp.run(inputs, uvp.Params())  # default: typical
    UV.validate(ures, inputs, "oracle")
    err = np.linalg.norm(ures.arrays["uv"][cov] - gt["uv"][cov], axis=-1)
    assert 1e-4 < np.median(err) < 0.01  # perturbed like Pixel3DMM, not replaced
    assert ((ures.arrays["mask"] > 0.5) == cov).mean() > 0.98


def test_list_of_image_files_and_explicit_capture(folder):
    files = [str(folder / f"view_{i:02d}.png") for i in range(4)]
    res = OracleUV().run({"frames": FakeArtifact(4, 96, {"input": files})}, OracleUV.Params(level="none"))
    assert res.arrays["mask"].shape == (4, 90, 90)
    params = OracleGeometry.Params(capture=str(folder), level="none")
    res = OracleGeometry().run({"frames": FakeArtifact(4, 96, {})}, params)
    assert res.arrays["depth"].shape == (4, 96, 96)
    digest = hashlib.sha256((folder / "synthetic.npz").read_bytes()).hexdigest()
    assert OracleGeometry().resources(params) == {"capture": f"sha256:{digest}"}
    assert OracleGeometry().resources(OracleGeometry.Params()) == {}


def test_user_errors(folder, tmp_path):
    with pytest.raises(UserError, match="synthetic.npz"):
        OracleGeometry().run({"frames": FakeArtifact(4, 96, {"input": str(tmp_path)})}, OracleGeometry.Params())
    with pytest.raises(UserError, match="vggtface synth"):
        OracleUV().run({"frames": FakeArtifact(4, 96, {})}, OracleUV.Params())
    with pytest.raises(UserError, match="3 views"):
        OracleGeometry().run({"frames": FakeArtifact(3, 96, {"input": str(folder)})}, OracleGeometry.Params())
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "synthetic.npz").write_bytes(b"not a zip")
    with pytest.raises(UserError, match="not a readable synthetic capture"):
        OracleUV().run({"frames": FakeArtifact(4, 96, {"input": str(bad)})}, OracleUV.Params())
    with pytest.raises(ValidationError, match="level"):
        OracleGeometry.Params(level="medium")
    with pytest.raises(ValidationError, match="seed"):
        OracleUV.Params(seed=-1)


class _TemplateParams(Params):
    path: str = "face.ply"
    spacing: float = 0.01


class _FileTemplate(Plugin):
    """A template plugin whose identity names its file (the content is the path here)."""

    stage = "template"
    name = "file-face"
    version = "2"
    Params = _TemplateParams
    location_params = ("path",)

    def resources(self, params):
        if params.path == "missing.ply":
            raise UserError("missing.ply does not exist")
        return {"ply": f"sha256:{params.path}"}


def _recorded(folder, tmp_path, template_params: _TemplateParams | None):
    """A copy of the capture whose capture.json records ``template_params`` of _FileTemplate (None: no record)."""
    out = tmp_path / "recorded"
    out.mkdir()
    for p in folder.iterdir():
        (out / p.name).write_bytes(p.read_bytes())
    info = json.loads((out / "capture.json").read_text())
    info["template"] = None if template_params is None else {
        "config": {"plugin": "file-face", **template_params.model_dump(mode="json")},
        "identity": _FileTemplate().identity(template_params),
    }
    (out / "capture.json").write_text(json.dumps(info))
    return out


def _others(template_params: _TemplateParams):
    return {"template": (_FileTemplate(), template_params)}


def test_the_template_check_compares_the_recorded_identity(folder, tmp_path):
    made = _TemplateParams(path="a.ply", spacing=0.02)
    capture = _recorded(folder, tmp_path, made)
    oracle, params = OracleGeometry(), OracleGeometry.Params(capture=str(capture))
    assert oracle.consistency(params, _others(_TemplateParams(path="a.ply", spacing=0.02))) is None
    # a missing template file: the template stage says so
    assert oracle.consistency(params, _others(_TemplateParams(path="missing.ply", spacing=0.02))) is None
    other = oracle.consistency(params, _others(_TemplateParams(path="a.ply")))
    assert "made with the template 'file-face' (spacing=0.02) but this run uses the template 'file-face'," in other
    assert "run with --set template=file-face --set template.spacing=0.02" in other
    files = oracle.consistency(params, _others(_TemplateParams(path="b.ply", spacing=0.02)))
    assert "as this run, but its files had other contents or the plugin another version" in files
    assert "{'ply': 'sha256:a.ply'}" in files and "{'ply': 'sha256:b.ply'}" in files


def test_the_oracle_suggests_the_recorded_template_for_its_capture(folder, tmp_path):
    made = _TemplateParams(path="a.ply", spacing=0.02)
    capture = _recorded(folder, tmp_path, made)
    oracle = OracleUV()
    want = {"template": {"plugin": "file-face", "path": "a.ply", "spacing": 0.02}}
    assert oracle.suggested_config(OracleUV.Params(capture=str(capture)), {}) == want
    frames = (None, SimpleNamespace(input=str(capture / "view_00.png")))  # a listed photo: its folder
    assert oracle.suggested_config(OracleUV.Params(), {"frames": frames}) == want
    assert oracle.suggested_config(OracleUV.Params(capture="s3://bucket/capture"), {}) == {}
    assert oracle.suggested_config(OracleUV.Params(capture=str(folder)), {}) == {}  # nothing recorded
    (capture / "capture.json").write_text(json.dumps({"template": {"config": {"plugin": "file-face"}}}))
    with pytest.raises(UserError, match="capture.json is damaged"):
        oracle.suggested_config(OracleUV.Params(capture=str(capture)), {})


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("synth") / "capture")


@pytest.mark.parametrize(
    "sets, used",
    [
        (["--set", "template=flame-face"], "'flame-face'"),
        (["--set", "template=procedural", "--set", "template.spacing=0.006"], "'procedural' (spacing=0.006)"),
    ],
)
def test_oracle_refuses_a_capture_made_with_another_template(
    capsys, capture, tmp_path, sets, used, shared, monkeypatch
):
    monkeypatch.setenv(
        "VGGTFACE_TEMPLATE", str(shared("data", "flame_face", "flame_face_template.ply"))
    )  # flame-face can run
    ws = tmp_path / "ws"
    err = clean(
        capsys,
        ["run", str(capture), "-w", str(ws), "--set", "geometry=oracle", "--set", "uv=oracle", *sets],
        "made with the template 'procedural'",
    )
    assert f"this run uses the template {used}" in err and "--set template=procedural" in err
    assert not (ws / "template").exists()  # refused before the first stage ran


def test_oracle_reads_a_capture_without_a_recorded_template(capsys, capture, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    for p in capture.iterdir():
        (old / p.name).write_bytes(p.read_bytes())
    info = json.loads((old / "capture.json").read_text())
    del info["template"]
    (old / "capture.json").write_text(json.dumps(info))
    assert (
        main(
            [
                "run",
                str(old),
                "-w",
                str(tmp_path / "ws"),
                "--set",
                "template=procedural",
                "--set",
                "geometry=oracle",
                "--set",
                "uv=oracle",
                "--until",
                "uv",
            ]
        )
        == 0
    )


def test_stage_run_of_an_oracle_checks_the_template_too(capsys, capture, tmp_path, shared, monkeypatch):
    monkeypatch.setenv("VGGTFACE_TEMPLATE", str(shared("data", "flame_face", "flame_face_template.ply")))
    ws = tmp_path / "ws"
    assert (
        main(["run", str(capture), "-w", str(ws), "--set", "geometry=oracle", "--set", "uv=oracle", "--until", "uv"])
        == 0
    )
    before = Workspace(ws).current("geometry").fingerprint
    # a --set for another stage is refused by `stage run` (it would be ignored) ...
    clean(
        capsys,
        ["stage", "run", "geometry", "-w", str(ws), "--set", "template=flame-face"],
        "runs only the geometry stage",
    )
    # ... so the template changes through its own stage, and the oracle stages then refuse it
    assert main(["stage", "run", "template", "-w", str(ws), "--set", "template=flame-face"]) == 0
    clean(
        capsys, ["stage", "run", "geometry", "-w", str(ws), "--set", "level=low"], "made with the template 'procedural'"
    )
    clean(capsys, ["stage", "run", "tracks", "-w", str(ws)], "this run uses the template 'flame-face'")
    assert Workspace(ws).current("geometry").fingerprint == before and Workspace(ws).current("tracks") is None
