"""The Python API (vggtface.api): a run made there is a full cache hit for `vggtface run`, and
the other way round; its arguments are checked as the CLI's are."""

from __future__ import annotations

import pytest

from tests.cli_support import clean, kept, synth_capture, toy_workspace
from vggtface.cli import main

ORDER_ = ("template", "frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh", "texture")


@pytest.fixture
def done(capsys, tmp_path):
    """A workspace with template, frames and geometry complete (toy plugins); returns its path."""
    return toy_workspace(capsys, tmp_path)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("synth") / "capture")


def test_force_with_a_typo_is_an_error(capsys, done):
    clean(capsys, ["run", str(done.parent), "-w", str(done), "--force", "sovle"], "--force sovle")
    assert kept(done)


def test_api_run_then_cli_run_is_a_full_cache_hit(capsys, capture, tmp_path):
    from vggtface import api
    from vggtface.errors import UserError

    ws = tmp_path / "ws"
    sets = ["geometry=oracle", "uv=oracle", "tracks.k=6"]
    outcomes = api.run(capture, ws, sets=sets, until="mesh")
    assert [o.stage for o in outcomes] == ["template", "frames", "geometry", "uv", "tracks", "fusion", "solve", "mesh"]
    assert all(o.status == "ran" for o in outcomes)
    capsys.readouterr()
    assert main(["run", str(capture), "-w", str(ws), *[a for s in sets for a in ("--set", s)], "--until", "mesh"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.strip().split()[:1] and line.split()[0] in ORDER_]
    assert [r[0] for r in rows] == [o.stage for o in outcomes] and all("cached" in r for r in rows), out
    assert [r[-1] for r in rows] == [o.fingerprint for o in outcomes]  # the same fingerprints

    mesh = api.open_artifact(ws, "mesh")
    assert mesh.fingerprint == outcomes[-1].fingerprint and mesh["vertices"].shape[1] == 3
    assert mesh.attrs["frame"] == "template" and "mesh.ply" in mesh.files()
    import warnings

    with warnings.catch_warnings():  # zarr warns 'Object at files is not recognized' on a walk; the API does not
        warnings.simplefilter("error")
        assert "vertices" in mesh.names() and {"images/view_000.jpg", "images/view_002.jpg"} <= set(mesh.files())
    assert api.config(ws)["tracks"]["k"] == 6
    again = api.run_stage("tracks", ws, sets=["k=8"])
    assert again.status == "ran" and api.open_artifact(ws, "tracks").attrs["params"]["k"] == 8
    assert api.open_artifact(ws, "tracks", outcomes[4].fingerprint).attrs["params"]["k"] == 6
    with pytest.raises(UserError, match="no complete 'tracks' store 0000"):
        api.open_artifact(ws, "tracks", "0000000000000000")
    with pytest.raises(UserError, match="Unknown stage 'bogus'"):
        api.run(capture, ws, config={"bogus": "x"})
