"""Test helpers: write hand-made artifacts, run the CLI in a subprocess, register example plugins,
solve problems with a known answer."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vggtface.artifacts import Workspace
from vggtface.plugin import Result
from vggtface.plugins.solve.problem import SolveProblem
from vggtface.synth.problems import make_case

PROJECT_ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_PLUGIN = PROJECT_ROOT / "examples" / "median-fusion-plugin"


def write_artifact(
    ws: Workspace, stage: str, fingerprint: str, arrays: dict, attrs: dict | None = None, plugin: str = "handmade"
) -> None:
    """Store arrays as a complete, current artifact of ``stage`` (bypassing any plugin)."""
    with ws.lock():
        with ws.begin(stage, fingerprint, {"stage": stage, "plugin": plugin, "fingerprint": fingerprint}) as pending:
            pending.write(Result(arrays=arrays, attrs=attrs or {}), {"seconds": 0.0})
            pending.commit()
    ws.set_current(stage, fingerprint, plugin)


def install_as_distribution(project: Path, site: Path) -> None:
    """Make ``project`` importable with its entry points from ``site`` without pip.

    Writes a ``*.dist-info`` (METADATA + entry_points.txt from the project's pyproject) and
    a ``.pth``-free layout: put ``site`` and the project folder on PYTHONPATH.
    """
    meta = tomllib.loads((project / "pyproject.toml").read_text())["project"]
    dist = site / f"{meta['name'].replace('-', '_')}-{meta['version']}.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    lines = []
    for group, eps in meta.get("entry-points", {}).items():
        lines.append(f"[{group}]")
        lines += [f"{name} = {target}" for name, target in eps.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")


def run_cli(
    args: list[str], *, extra_path: list[Path] = (), env: dict | None = None, timeout: float = 600
) -> subprocess.CompletedProcess:
    """Run ``python -m vggtface ...`` in a subprocess; returns the completed process (text)."""
    e = dict(os.environ)
    e["VGGTFACE_QUIET"] = "1"
    if extra_path:
        e["PYTHONPATH"] = os.pathsep.join(
            [str(p) for p in extra_path] + ([e["PYTHONPATH"]] if e.get("PYTHONPATH") else [])
        )
    e.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "vggtface", *args], capture_output=True, text=True, env=e, timeout=timeout
    )


@dataclass
class SolveCase:
    """A self-made solve problem (``problem``) and its ground truth (same world frame)."""

    problem: SolveProblem
    true_points: np.ndarray
    true_extrinsic: np.ndarray
    true_intrinsic: np.ndarray
    outliers: np.ndarray


def solve_case(**kw) -> SolveCase:
    """``vggtface.synth.problems.make_case(**kw)`` with its arrays as the solve plugins' SolveProblem."""
    case = make_case(**kw)
    return SolveCase(
        SolveProblem(**case.arrays), case.true_points, case.true_extrinsic, case.true_intrinsic, case.outliers
    )
