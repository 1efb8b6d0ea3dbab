"""vggtface.suggestions: the run's plugins fill only the stages nobody chose, the earliest first."""

from __future__ import annotations

import pytest
from pydantic import Field

from vggtface import registry
from vggtface.plugin import Params, Plugin
from vggtface.suggestions import planned_choices, with_suggestions


class SuggestParams(Params):
    n: int = Field(0, ge=0, description="vertices of the toy template to suggest (0: suggest nothing)")


def _suggester(stage: str):
    class Suggester(Plugin):
        name = "suggester"
        Params = SuggestParams

        def suggested_config(self, params, others):
            if not params.n:
                return {}
            return {"template": {"plugin": "toy", "n": params.n}, "no-such-stage": {"plugin": "x"}}

    Suggester.stage = stage
    return Suggester


@pytest.fixture()
def suggesters(monkeypatch):
    for stage in ("geometry", "uv"):
        monkeypatch.setitem(registry._LOCAL, (stage, "suggester"), _suggester(stage))


def test_a_suggestion_fills_a_stage_nobody_chose(suggesters):
    cfg = {"geometry": {"plugin": "suggester", "n": 5}}
    assert with_suggestions(cfg) == {"template": {"plugin": "toy", "n": 5}, **cfg}
    assert with_suggestions({"geometry": {"plugin": "suggester"}}) == {"geometry": {"plugin": "suggester"}}


def test_a_stage_chosen_by_the_settings_or_the_saved_configuration_is_kept(suggesters):
    cfg = {"geometry": {"plugin": "suggester", "n": 5}, "template": {"plugin": "procedural"}}
    assert with_suggestions(cfg) == cfg
    mine = {"geometry": {"plugin": "suggester", "n": 5}}
    assert with_suggestions(mine, saved={"template": {"plugin": "flame-face"}}) == mine


def test_the_earliest_suggesting_stage_wins_and_the_saved_plugins_suggest_too(suggesters):
    cfg = {"geometry": {"plugin": "suggester", "n": 5}, "uv": {"plugin": "suggester", "n": 6}}
    assert with_suggestions(cfg)["template"] == {"plugin": "toy", "n": 5}
    saved = {"uv": {"plugin": "suggester", "n": 6}}
    assert with_suggestions({}, saved=saved) == {"template": {"plugin": "toy", "n": 6}}


def test_a_stage_that_does_not_resolve_is_left_to_the_run(suggesters):
    cfg = {
        "geometry": {"plugin": "suggester", "n": 5},
        "tracks": {"plugin": "knn-uv", "no_such_param": 1},
        "solve": {"plugin": "no-such-solver"},
    }
    assert with_suggestions(cfg)["template"] == {"plugin": "toy", "n": 5}
    planned = planned_choices(cfg)
    assert "tracks" not in planned and "solve" not in planned and planned["geometry"][1].n == 5
