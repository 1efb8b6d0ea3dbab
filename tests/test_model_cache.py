"""The per-process model cache the batch workers rely on: one load per key, one model per kind."""

from __future__ import annotations

import pytest

from vggtface import model_cache
from vggtface.batch.captures import Capture, normalise
from vggtface.errors import UserError


def test_one_load_per_key_and_one_model_per_kind(monkeypatch):
    monkeypatch.setattr(model_cache, "_ENTRIES", {})
    monkeypatch.setattr(model_cache, "_LOADS", model_cache.Counter())
    built = []

    def loader(tag):
        def load():
            built.append(tag)
            return object()
        return load

    a = model_cache.cached_model("vggt", ("w1", "cpu", "float32"), loader("a"))
    assert model_cache.cached_model("vggt", ("w1", "cpu", "float32"), loader("again")) is a  # reused, not rebuilt
    b = model_cache.cached_model("pixel3dmm", ("ckpt", "cpu"), loader("b"))
    assert model_cache.cached_model("vggt", ("w1", "cpu", "float32"), loader("x")) is a and b is not a
    c = model_cache.cached_model(
        "vggt", ("w1", "cpu", "bfloat16"), loader("c")
    )  # another dtype: a new load replaces it
    assert c is not a and model_cache.cached_model("vggt", ("w1", "cpu", "bfloat16"), loader("y")) is c
    assert built == ["a", "b", "c"] and model_cache.load_counts() == {"vggt": 2, "pixel3dmm": 1}
    assert len(model_cache._ENTRIES) == 2  # never two networks of one kind
    model_cache.clear("vggt")
    model_cache.cached_model("vggt", ("w1", "cpu", "bfloat16"), loader("d"))
    assert built[-1] == "d" and model_cache.load_counts()["vggt"] == 3


def test_capture_names(tmp_path):
    caps = normalise(
        [
            str(tmp_path / "a"),
            str(tmp_path / "x" / "a"),
            Capture(str(tmp_path / "v.mp4")),
            Capture(str(tmp_path / "b"), name="a-2"),
        ]
    )
    assert [c.name for c in caps] == ["a", "a-3", "v", "a-2"]  # an explicit name is never taken by a generated one
    with pytest.raises(UserError, match="Two captures are named 's1'"):
        normalise([Capture(str(tmp_path / "a"), name="s1"), Capture(str(tmp_path / "b"), name="s1")])
