"""The run's plugins fill the stages it leaves to their defaults (:meth:`vggtface.plugin.Plugin.suggested_config`).

``vggtface run`` and the batch's first phase apply this before the pipeline starts: so
``vggtface synth capture/ && vggtface run capture/ --set geometry=oracle --set uv=oracle``
runs on the template the capture was made with, offline, because the oracle plugins suggest it.
"""

from __future__ import annotations

from typing import Any, Mapping

from vggtface.config import Config, defaults, merge
from vggtface.errors import UserError
from vggtface.plugin import Params, Plugin
from vggtface.registry import load, make_params
from vggtface.stages import ORDER


def planned_choices(planned: Mapping[str, Mapping[str, Any]]) -> dict[str, tuple[Plugin, Params]]:
    """stage -> (plugin, params) of every stage of ``planned`` whose plugin loads and whose params
    validate (the others are left out here: the run itself reports them)."""
    out: dict[str, tuple[Plugin, Params]] = {}
    for stage in ORDER:
        entry = dict(planned.get(stage) or {})
        try:
            plugin = load(stage, str(entry.pop("plugin", "")))
            out[stage] = (plugin, make_params(stage, plugin, entry))
        except UserError:
            continue
    return out


def with_suggestions(config: Config, saved: Config | None = None) -> Config:
    """``config`` plus what the run's plugins suggest for the stages that neither ``config``
    (``--config``, ``--set``) nor the workspace's ``saved`` configuration chooses; of two
    suggestions for one stage, the earlier suggesting stage's (pipeline order) is taken."""
    saved = saved or {}
    chosen = set(config) | set(saved)
    if chosen >= set(ORDER):
        return config
    others = planned_choices(merge(defaults(), saved, config))
    suggested: Config = {}
    for plugin, params in others.values():
        for stage, entry in plugin.suggested_config(params, others).items():
            if stage in ORDER and stage not in chosen and stage not in suggested:
                suggested[stage] = dict(entry)
    return merge(suggested, config) if suggested else config
