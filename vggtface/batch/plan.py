"""Phases of a capture and the worker pools that run them (scheduling by stage, not by subject).

The stages are cut, in pipeline order, into phases that each run on one pool: the model
stages (``geometry``: VGGT, ``uv``: Pixel3DMM and its face-parser masks) each on a pool of
long-lived model workers that keep their network loaded; every other stage (template, frames,
tracks, fusion, solve, mesh) on the ``cpu`` pool. With the default graph that gives four
phases per capture::

    prepare (cpu: template, frames) -> geometry -> uv -> finish (cpu: tracks, fusion, solve, mesh)

so a model worker takes capture k+1 while a CPU worker solves capture k.
"""

from __future__ import annotations

from dataclasses import dataclass

from vggtface.errors import UserError
from vggtface.stages import ORDER

MODEL_STAGES: tuple[str, ...] = ("geometry", "uv")
"""Stages whose plugins run networks: each gets its own pool of model workers."""

CPU_POOL = "cpu"


@dataclass(frozen=True)
class Phase:
    name: str
    pool: str
    stages: tuple[str, ...]


def phases(until: str | None = None) -> list[Phase]:
    """The phases of one capture, up to and including stage ``until`` (default: all)."""
    if until is not None and until not in ORDER:
        raise UserError(f"--until {until}: unknown stage; stages are: {', '.join(ORDER)}.")
    stages = ORDER if until is None else ORDER[: ORDER.index(until) + 1]
    groups: list[tuple[str, list[str]]] = []
    for stage in stages:
        pool = stage if stage in MODEL_STAGES else CPU_POOL
        if groups and groups[-1][0] == pool:
            groups[-1][1].append(stage)
        else:
            groups.append((pool, [stage]))
    out = []
    for i, (pool, names) in enumerate(groups):
        if pool != CPU_POOL:
            name = pool
        elif i == 0:
            name = "prepare"
        elif i == len(groups) - 1:
            name = "finish"
        else:
            name = f"cpu{i}"
        out.append(Phase(name, pool, tuple(names)))
    return out


def pools(plan: list[Phase]) -> list[str]:
    """The pools a plan uses, model pools first."""
    seen = [p.pool for p in plan if p.pool != CPU_POOL]
    return list(dict.fromkeys(seen)) + ([CPU_POOL] if any(p.pool == CPU_POOL for p in plan) else [])


def parse_workers(items: list[str] | str | None) -> dict[str, int]:
    """``--workers cpu=3,geometry=1`` (or repeated) -> {"cpu": 3, "geometry": 1}."""
    if not items:
        return {}
    if isinstance(items, str):
        items = [items]
    out: dict[str, int] = {}
    for item in items:
        for part in [p for p in item.split(",") if p.strip()]:
            key, sep, value = part.partition("=")
            key = key.strip()
            if not sep or key not in (*MODEL_STAGES, CPU_POOL):
                raise UserError(f"--workers '{part}' must look like cpu=N, geometry=N or uv=N.")
            try:
                n = int(value)
            except ValueError:
                n = 0
            if n < 1:
                raise UserError(f"--workers '{part}': the number of workers must be a whole number of at least 1.")
            out[key] = n
    return out
