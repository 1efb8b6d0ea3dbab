"""Shared by the batch tests: tiny synthetic captures, a broken one, and `vggtface run` references.

Everything is made once per test session under pytest's base temporary folder (several test
modules use the same captures and reference workspaces).
"""

from __future__ import annotations

import numpy as np
from pathlib import Path

from vggtface.cli import main
from vggtface.demo import make_synthetic_capture

SETS = [
    "geometry=oracle", "uv=oracle", "template=procedural", "template.subdivision=0", "solve.max_iterations=10",
]
"""The batch tests' settings: oracle backbone and UV, the coarse procedural template."""
UNTIL = "mesh"
NAMES = ("c0", "c1", "c2")
BROKEN_SENTENCE = "Cannot read 1 photo(s): view_00.png"


def set_args(sets=SETS) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


def captures(base: Path) -> dict[str, Path]:
    """Three 4-view 64 px synthetic captures c0..c2 and ``broken`` (one photo is not an image)."""
    root = base / "batch-captures"
    out = {}
    for i, name in enumerate(NAMES):
        folder = root / name
        if not (folder / "synthetic.npz").exists():
            make_synthetic_capture(folder, views=4, size=64, seed=i + 1, template_sets=["template.subdivision=0"])
        out[name] = folder
    broken = root / "broken"
    if not broken.exists():
        broken.mkdir(parents=True)
        (broken / "view_00.png").write_bytes(b"not an image")
        (broken / "view_01.png").write_bytes((out["c0"] / "view_01.png").read_bytes())
    out["broken"] = broken
    return out


def reference(base: Path, name: str) -> Path:
    """The workspace of `vggtface run CAPTURE --until mesh` on capture ``name`` (made once)."""
    caps = captures(base)
    ws = base / "batch-reference" / name
    if not (ws / "config.json").exists():
        assert main(["run", str(caps[name]), "-w", str(ws), "--until", UNTIL, *set_args()]) == 0
    return ws


def mesh_arrays(ws) -> dict[str, np.ndarray]:
    from vggtface.artifacts import Workspace

    art = Workspace(ws).current("mesh")
    return {k: art[k] for k in ("vertices", "faces", "uvs", "kept")}


def stage_fingerprints(ws) -> dict[str, str]:
    from vggtface.artifacts import Workspace
    from vggtface.stages import ORDER

    w = Workspace(ws)
    out = {}
    for stage in ORDER[: ORDER.index(UNTIL) + 1]:
        art = w.current(stage)
        out[stage] = None if art is None else art.fingerprint
    return out
