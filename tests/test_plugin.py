"""The plugin contract: what a plugin receives (ArtifactView), where UserError lives."""

from __future__ import annotations

import numpy as np

from tests.doubles.artifact_double import ArtifactDouble
from tests.helpers import write_artifact
from vggtface import errors, plugin
from vggtface.artifacts import Workspace
from vggtface.plugin import ArtifactView


def test_user_error_has_its_own_module_and_the_old_import_still_works():
    assert plugin.UserError is errors.UserError
    assert errors.UserError.__module__ == "vggtface.errors"


def test_a_stored_artifact_and_the_test_double_both_offer_what_a_plugin_may_read(tmp_path):
    ws = Workspace(tmp_path / "ws")
    write_artifact(
        ws, "tracks", "t0", {"visible": np.ones((2, 3), bool), "regions/eyes": np.zeros((3, 2), np.float32)}, {"k": 1}
    )
    stored = ws.current("tracks")
    double = ArtifactDouble({"visible": np.ones((2, 3), bool), "regions/eyes": np.zeros((3, 2), np.float32)}, {"k": 1})
    for art in (stored, double):
        assert isinstance(art, ArtifactView)
        assert art.shape("visible") == (2, 3) and "regions/eyes" in art and "nothing" not in art
        assert art.names() == ["regions/eyes", "visible"]
        assert art["visible"].dtype == bool and art.attrs["k"] == 1
    assert not isinstance(object(), ArtifactView)


def test_the_registry_scans_the_installed_distributions_once_and_agrees_with_importlib(monkeypatch):
    from importlib.metadata import entry_points

    from vggtface import registry

    scans = []
    real = registry.entry_points
    monkeypatch.setattr(registry, "entry_points", lambda: scans.append(1) or real())
    registry.rescan()
    for stage in ("frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh", "template"):
        expected = {ep.name: ep.value for ep in entry_points(group=f"vggtface.{stage}")}
        assert {name: ep.value for name, ep in registry._entry_points(stage).items()} == expected
    assert "ceres-topba" in registry.names("solve") and len(scans) == 1
    registry.rescan()
    registry.names("solve")
    assert len(scans) == 2


class _FileParams(plugin.Params):
    path: str = "a.ply"
    scale: float = 1.0
    rows: int = 3


class _FilePlugin(plugin.Plugin):
    stage = "template"
    name = "file"
    version = "4"
    Params = _FileParams
    location_params = ("path",)

    def resources(self, params):
        return {"z": "sha256:2", "ply": f"sha256:{params.path}"}


def test_changed_params_leave_out_the_defaults_and_the_location_params():
    p = _FilePlugin()
    assert p.changed_params(_FileParams(path="b.ply", scale=2.0, rows=3)) == {"scale": 2.0}
    assert p.changed_params(_FileParams()) == {}


def test_a_plugins_identity_is_its_name_version_changed_params_and_resources():
    p = _FilePlugin()
    ident = p.identity(_FileParams(path="b.ply", rows=5))
    assert ident == {
        "plugin": "file",
        "version": "4",
        "settings": {"rows": 5},
        "resources": {"ply": "sha256:b.ply", "z": "sha256:2"},
    }
    assert list(ident["resources"]) == ["ply", "z"]  # sorted, as JSON compares them
    assert plugin.Plugin().suggested_config(plugin.Params(), {}) == {}  # the default hook suggests nothing
