"""CONTRIBUTING.md stays true: every file or folder it names exists, every name it says a test
file holds is there, and the entry-point groups it names are the project's."""

from __future__ import annotations

import re
import tomllib

from tests.helpers import PROJECT_ROOT

GUIDE = (PROJECT_ROOT / "CONTRIBUTING.md").read_text()


def _named_paths() -> set[str]:
    """Backticked repository paths (``a/b.py``, ``plugins/solve/``, root ``*.toml``/``*.md``), placeholders left out."""
    out = set()
    for token in re.findall(r"`([^`\s]+)`", GUIDE):
        if token == "LICENSE":
            out.add(token)
        elif "<" in token or ":" in token or token.startswith(("-", ".venv", "vggtface.")) or not token.strip("/"):
            continue
        elif "/" in token or token.endswith((".toml", ".md")):
            out.add(token.rstrip("/"))
    return out


def test_every_path_the_guide_names_exists():
    paths = _named_paths()
    assert {"plugins/tracks/knn_uv.py", "examples/median-fusion-plugin", "tests/test_layers.py", "LICENSE"} <= paths
    missing = sorted(p for p in paths if not (PROJECT_ROOT / p).exists())
    assert not missing, f"CONTRIBUTING.md names files that do not exist: {missing}"


def test_the_names_it_puts_in_test_files_are_there():
    pairs = re.findall(r"`(\w+)`\s+of\s+`(tests/[\w/]+\.py)`", GUIDE)
    assert len(pairs) >= 3, pairs
    for name, path in pairs:
        assert re.search(rf"^{name}\b", (PROJECT_ROOT / path).read_text(), re.M), f"{path} has no {name}"


def test_the_groups_it_names_are_the_projects():
    groups = set(tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())["project"]["entry-points"])
    named = set(
        re.findall(r"(vggtface\.(?:bench|template|frames|geometry|uv|tracks|fusion|solve|mesh|texture))\b", GUIDE)
    )
    assert named and named <= groups
