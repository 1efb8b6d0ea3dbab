"""Tests mirror the package: ``tests/plugins/test_<dir>[_<topic>].py`` tests ``plugins/<dir>/``,
``tests/test_<module>[_<topic>].py`` a core module or package (``vggtface/<module>.py``,
``vggtface/<package>/``, ``stages/``), and the few that test the whole (``<topic>[_<more>]``) are listed in
:data:`TOPICS` with what they test."""

from __future__ import annotations

from pathlib import Path

from tests.helpers import PROJECT_ROOT

TOPICS = {
    "end_to_end": "whole-pipeline runs (the demo's inputs, real photos)",
    "examples": "the example plugin package, installed",
    "ci_skips": "the CI's skip check (.ci/check_skips.py)",
    "imports_layout": "where the project's imports sit (module top or function)",
    "layers": "which way the project's imports point",
    "contributing": "CONTRIBUTING.md names real files and names in them",
    "readme": "the README's commands parse",
    "packaging": "pyproject.toml against the tree (packages, entry points, version)",
    "tests_mirror": "this file",
}
"""Top-level test files that mirror no single module: name -> what they test."""


def _prefixes(stem: str) -> list[str]:
    """``a_b_c`` -> ``a``, ``a_b``, ``a_b_c``."""
    parts = stem.split("_")
    return ["_".join(parts[: i + 1]) for i in range(len(parts))]


def misplaced(root: Path = PROJECT_ROOT) -> list[str]:
    """Test files whose name mirrors no plugin folder, core module or listed topic."""
    plugins = {p.name for p in (root / "plugins").iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    core = {p.stem for p in (root / "vggtface").glob("*.py")} | {
        p.name for p in (root / "vggtface").iterdir() if p.is_dir()
    }
    core |= {"stages"}
    bad = []
    for path in sorted((root / "tests" / "plugins").glob("test_*.py")):
        if not set(_prefixes(path.stem.removeprefix("test_"))) & plugins:
            bad.append(f"{path.relative_to(root)}: no plugins/<dir> of that name")
    for path in sorted((root / "tests").glob("test_*.py")):
        stem = path.stem.removeprefix("test_")
        if not set(_prefixes(stem)) & (core | set(TOPICS)):
            bad.append(
                f"{path.relative_to(root)}: no vggtface/<module> of that name (a plugin's tests go in tests/plugins/)"
            )
    return bad


def test_every_test_file_mirrors_the_code_it_tests():
    assert misplaced() == []


def test_the_check_names_a_misplaced_file(tmp_path):
    for folder in ("plugins/solve", "vggtface/batch", "tests/plugins"):
        (tmp_path / folder).mkdir(parents=True)
    (tmp_path / "plugins" / "solve" / "__init__.py").write_text("")
    (tmp_path / "vggtface" / "geometry.py").write_text("")
    for name in (
        "tests/plugins/test_solve_confidence.py",
        "tests/plugins/test_confidence.py",
        "tests/test_geometry.py",
        "tests/test_batch_ray.py",
        "tests/test_reliability.py",
        "tests/test_layers.py",
    ):
        (tmp_path / name).write_text("")
    assert misplaced(tmp_path) == [
        "tests/plugins/test_confidence.py: no plugins/<dir> of that name",
        "tests/test_reliability.py: no vggtface/<module> of that name (a plugin's tests go in tests/plugins/)",
    ]
    assert set(TOPICS) >= {"layers"}
