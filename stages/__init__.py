"""Stage contracts, in pipeline order. ``STAGES`` maps stage name -> :class:`StageContract`."""

from __future__ import annotations

from vggtface.contracts import StageContract
from vggtface.stages import fusion, frames, geometry, mesh, solve, template, texture, tracks, uv

STAGES: dict[str, StageContract] = {
    c.name: c
    for c in (
        template.CONTRACT,
        frames.CONTRACT,
        geometry.CONTRACT,
        uv.CONTRACT,
        tracks.CONTRACT,
        fusion.CONTRACT,
        solve.CONTRACT,
        mesh.CONTRACT,
        texture.CONTRACT,
    )
}
ORDER: list[str] = list(STAGES)

DEFAULT_PLUGINS: dict[str, str] = {
    "template": "flame-face",
    "frames": "auto",
    "geometry": "vggt",
    "uv": "pixel3dmm",
    "tracks": "knn-uv",
    "fusion": "mean",
    "solve": "ceres-topba",
    "mesh": "template",
    "texture": "bake",
}


def upstream_closure(stage: str) -> list[str]:
    """All stages ``stage`` depends on (transitively), in pipeline order, itself included."""
    need = {stage}
    for name in reversed(ORDER):
        if name in need:
            need.update(STAGES[name].inputs)
    return [s for s in ORDER if s in need]


def downstream_of(stage: str) -> list[str]:
    """Stages that read ``stage`` directly or transitively, in pipeline order."""
    out: list[str] = []
    for name in ORDER:
        if stage in STAGES[name].inputs or any(u in STAGES[name].inputs for u in out):
            out.append(name)
    return out
