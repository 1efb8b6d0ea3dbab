"""The stage graph: who reads the template, and the contracts bound by it."""

from __future__ import annotations

import numpy as np
import pytest

from tests.doubles.artifact_double import ArtifactDouble
from vggtface.errors import UserError
from vggtface.plugin import Result
from vggtface.stages import ORDER, STAGES, upstream_closure


def _template(n: int) -> ArtifactDouble:
    return ArtifactDouble(
        {
            "vertices": np.zeros((n, 3), np.float32),
            "faces": np.zeros((1, 3), np.int32),
            "uvs": np.zeros((n, 2), np.float32),
        }
    )


def test_the_template_is_a_declared_input_of_every_stage_that_reads_it():
    for stage in ("tracks", "fusion", "solve", "mesh"):
        assert "template" in STAGES[stage].inputs, stage
    assert not any(name.startswith("template/") for name in STAGES["tracks"].arrays)  # no copy travels in tracks
    assert upstream_closure("fusion") == ["template", "frames", "geometry", "uv", "tracks", "fusion"]
    assert ORDER[0] == "template"


def test_fusion_points_are_checked_against_the_template_vertex_count():
    inputs = {
        "template": _template(5),
        "tracks": ArtifactDouble({"visible": np.ones((2, 5), bool)}),
        "geometry": ArtifactDouble({}),
    }
    ok = Result(arrays={"points": np.zeros((5, 3), np.float32), "seen": np.ones(5, bool)})
    STAGES["fusion"].validate(ok, inputs, "mean")
    bad = Result(arrays={"points": np.zeros((4, 3), np.float32), "seen": np.ones(4, bool)})
    with pytest.raises(UserError, match=r"'points' with shape \[4, 3\], expected \[5,3\]"):
        STAGES["fusion"].validate(bad, inputs, "mean")
