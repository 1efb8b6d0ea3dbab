"""Cache semantics of the pipeline runner on small in-process plugins; a failed run leaves config.json as it was."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from vggtface.artifacts import Workspace
from vggtface.config import merge
from vggtface.pipeline import Pipeline
from vggtface.errors import UserError

from tests import toy_plugins as toy
from tests.cli_support import TOYS, clean, kept, toy_workspace

STAGES = ["template", "frames", "geometry"]


@pytest.fixture(autouse=True)
def _toys():
    toy.register_all()
    toy.CALLS.clear()
    yield


def run(ws, **over):
    cfg = merge(toy.TOY_CONFIG, over)
    return {o.stage: o for o in Pipeline(ws, cfg).run(STAGES)}


def test_first_run_writes_complete_stores_with_attrs(tmp_path):
    out = run(tmp_path / "ws")
    assert [o.status for o in out.values()] == ["ran"] * 3
    ws = Workspace(tmp_path / "ws")
    art = ws.current("geometry")
    for key in (
        "stage",
        "plugin",
        "plugin_version",
        "params",
        "inputs",
        "fingerprint",
        "vggtface_version",
        "created",
        "seconds",
        "complete",
    ):
        assert key in art.attrs, key
    assert art.attrs["complete"] is True
    assert art.attrs["inputs"] == {"frames": out["frames"].fingerprint}
    assert art.attrs["params"]["depth"] == 1.0
    np.testing.assert_allclose(art["depth"], 7.0)
    assert (tmp_path / "ws" / "geometry" / f"{art.fingerprint}.zarr" / "zarr.json").is_file()
    cur = json.loads((tmp_path / "ws" / "geometry" / "current.json").read_text())
    assert cur["fingerprint"] == art.fingerprint


def test_cached_rerun_runs_nothing(tmp_path):
    first = run(tmp_path / "ws")
    toy.CALLS.clear()
    second = run(tmp_path / "ws")
    assert toy.CALLS == {}
    assert all(o.status == "cached" for o in second.values())
    assert {s: o.fingerprint for s, o in first.items()} == {s: o.fingerprint for s, o in second.items()}


def test_param_change_reruns_that_stage_and_downstream_only(tmp_path):
    run(tmp_path / "ws")
    toy.CALLS.clear()
    out = run(tmp_path / "ws", frames={"value": 9})
    assert toy.CALLS == {"frames": 1, "geometry": 1}
    assert out["template"].status == "cached"
    np.testing.assert_allclose(Workspace(tmp_path / "ws").current("geometry")["depth"], 9.0)
    toy.CALLS.clear()
    run(tmp_path / "ws", frames={"value": 9}, geometry={"depth": 2.0})
    assert toy.CALLS == {"geometry": 1}


def test_switching_back_reuses_the_earlier_result(tmp_path):
    a = run(tmp_path / "ws")
    run(tmp_path / "ws", geometry={"depth": 3.0})
    toy.CALLS.clear()
    back = run(tmp_path / "ws")
    assert toy.CALLS == {}
    assert back["geometry"].fingerprint == a["geometry"].fingerprint
    ws = Workspace(tmp_path / "ws")
    assert ws.current("geometry").fingerprint == a["geometry"].fingerprint
    assert len(ws.runs("geometry")) == 2


def test_incomplete_store_is_never_read(tmp_path):
    out = run(tmp_path / "ws")
    ws = Workspace(tmp_path / "ws")
    fp = out["geometry"].fingerprint
    meta = tmp_path / "ws" / "geometry" / f"{fp}.zarr" / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"]["complete"] = False
    meta.write_text(json.dumps(doc))
    assert not ws.is_complete("geometry", fp)
    assert ws.current("geometry") is None
    toy.CALLS.clear()
    again = run(tmp_path / "ws")
    assert toy.CALLS == {"geometry": 1}
    assert again["geometry"].fingerprint == fp and ws.is_complete("geometry", fp)


def test_failed_stage_keeps_upstream_and_leaves_no_store(tmp_path):
    with pytest.raises(UserError, match="geometry plugin 'toy' returned 'depth' with shape"):
        run(tmp_path / "ws", geometry={"bad_views": True})
    ws = Workspace(tmp_path / "ws")
    assert ws.current("frames") is not None
    assert ws.current("geometry") is None
    assert not any(p.name.startswith(".tmp-") for p in (tmp_path / "ws" / "geometry").iterdir())


def test_second_writer_gets_a_clear_error(tmp_path):
    ws = Workspace(tmp_path / "ws")
    with ws.lock():
        with pytest.raises(UserError, match="is in use by process"):
            run(tmp_path / "ws")


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path):
    ws = Workspace(tmp_path / "ws")
    os.makedirs(tmp_path / "ws")
    import socket

    (tmp_path / "ws" / ".vggtface.lock").write_text(json.dumps({"pid": 2**22 + 12345, "host": socket.gethostname()}))
    out = run(ws)
    assert out["geometry"].status == "ran"
    assert not (tmp_path / "ws" / ".vggtface.lock").exists()


def test_memory_filesystem_workspace():
    import fsspec

    url = "memory://vggtface-test-ws"
    memory = fsspec.filesystem("memory")
    if memory.exists("/vggtface-test-ws"):
        memory.rm("/vggtface-test-ws", recursive=True)
    first = run(url)
    toy.CALLS.clear()
    second = run(url)
    assert toy.CALLS == {}
    assert second["geometry"].fingerprint == first["geometry"].fingerprint
    art = Workspace(url).current("geometry")
    np.testing.assert_allclose(art["depth"], 7.0)
    run(url, geometry={"depth": 5.0})
    assert len(Workspace(url).runs("geometry")) == 2


def test_unknown_plugin_and_bad_param_name_the_problem(tmp_path):
    with pytest.raises(UserError, match=r"Unknown geometry plugin 'nope'; installed geometry plugins: .*toy"):
        run(tmp_path / "ws", geometry={"plugin": "nope"})
    with pytest.raises(
        UserError, match=r"Unknown parameter geometry\.dpth .*its parameters are: bad_views, depth, sleep"
    ):
        run(tmp_path / "ws", geometry={"dpth": 1})
    with pytest.raises(UserError, match=r"Invalid value 'abc' for geometry\.depth"):
        run(tmp_path / "ws", geometry={"depth": "abc"})


def test_stage_run_needs_upstream(tmp_path):
    ws = Workspace(tmp_path / "ws")
    os.makedirs(tmp_path / "ws")
    pipe = Pipeline(ws, toy.TOY_CONFIG)
    with pytest.raises(UserError, match="needs the 'frames' artifact"):
        pipe.run_stage("geometry")
    run(tmp_path / "ws")
    toy.CALLS.clear()
    pipe = Pipeline.from_workspace(ws, {"geometry": {"depth": 4.0}})
    out = pipe.run_stage("geometry")
    assert out.status == "ran" and toy.CALLS == {"geometry": 1}
    np.testing.assert_allclose(ws.current("geometry")["depth"], 28.0)


def test_plugin_warnings_are_told_once_per_run_and_again_from_the_cache(tmp_path):
    """A plugin's attrs['warnings'] reach the user when the stage runs and each time it is
    later read from the cache (a degenerate solve stays visible)."""
    from vggtface import registry
    from vggtface.plugin import Result

    class WarningTemplate(toy.ToyTemplate):
        name = "toy-warns"

        def run(self, inputs, params):
            out = super().run(inputs, params)
            return Result(arrays=out.arrays, attrs={"warnings": ["the fan is degenerate"]})

    registry.register("template", "toy-warns", WarningTemplate)
    for expected_status in ("ran", "cached"):
        events = []
        pipe = Pipeline(tmp_path / "ws", merge(toy.TOY_CONFIG, {"template": {"plugin": "toy-warns"}}))
        pipe.on_event = lambda stage, outcome, message: events.append(
            (stage, outcome.status if outcome else None, message)
        )
        pipe.run(["template"])
        warnings = [m for s, o, m in events if m.startswith("warning:")]
        assert warnings == ["warning: template: the fan is degenerate"], (expected_status, events)
        assert any(o == expected_status for s, o, m in events if s == "template")


def test_config_json_survives_a_failed_run(capsys, tmp_path):
    done = toy_workspace(capsys, tmp_path)
    before = json.loads((done / "config.json").read_text())
    clean(capsys, ["run", str(done.parent), "-w", str(done), *TOYS, "--set", "geometry.bad_views=true"], "geometry")
    assert json.loads((done / "config.json").read_text()) == before and kept(done)
