"""geometry=oracle and uv=oracle: capture lookup, contract-shaped output, resources, errors."""

from __future__ import annotations

import hashlib
from importlib.metadata import entry_points

import numpy as np
import pytest
from pydantic import ValidationError

from vggtface.errors import UserError
from vggtface.plugins.synthetic.oracle import OracleGeometry, OracleUV
from vggtface.synth import geometry_observation, load_capture, make_capture, uv_observation, write_capture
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
    plugin = OracleGeometry()
    params = plugin.Params(level="low", seed=3)
    res = plugin.run(inputs, params)
    GEOMETRY.validate(res, inputs, "oracle")
    expected = geometry_observation(load_capture(folder, images=False), "low", 3)
    assert all(np.array_equal(res.arrays[k], expected[k]) for k in expected)
    assert res.attrs["level"] == "low" and res.attrs["metres_per_unit"] > 0
    uvp = OracleUV()
    ures = uvp.run(inputs, uvp.Params())
    UV.validate(ures, inputs, "oracle")
    ref = uv_observation(load_capture(folder, images=False), "typical", 0)
    assert np.array_equal(ures.arrays["uv"], ref["uv"]) and np.array_equal(ures.arrays["mask"], ref["mask"])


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
