"""The import rule (issue 13): a function-level import is for a heavy package only.

Inside a function, ``plugins/``, ``stages/`` and ``vggtface/`` may import the project's own
modules only where ALLOWED names the pair (importing file, target module) with the reason:
the target pulls a heavy package (torch, ...) at its top, importing it at the top would make a
cycle, or (``start-up:``) it serves one command only and ``import vggtface.cli`` (every
command's start, a cached ``run`` included) must not pay for it. Everything else (the project's
light modules) is imported at module top, so the dependencies of a module are read in its first lines.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREES = {"vggtface": "vggtface", "plugins": "vggtface.plugins", "stages": "vggtface.stages"}
HEAVY = ("torch", "pycolmap", "pyceres", "cv2", "av", "scipy", "trimesh", "pymeshlab", "zarr")

ALLOWED: dict[tuple[str, str], str] = {
    ("plugins/vggt/runtime.py", "vggtface.plugins.vggt.model"): "pulls torch",
    ("plugins/pixel3dmm/loader.py", "vggtface.plugins.pixel3dmm.network"): "pulls torch",
    ("vggtface/bench/vggt.py", "vggtface.plugins.vggt.model"): "pulls torch",
    ("vggtface/bench/models.py", "vggtface.plugins.vggt.model"): "pulls torch",
    ("vggtface/bench/models.py", "vggtface.plugins.pixel3dmm.network"): "pulls torch",
    ("vggtface/bench/uv_precision.py", "vggtface.plugins.pixel3dmm.network"): "pulls torch",
    ("vggtface/bench/batch.py", "vggtface.plugins.vggt.model"): "pulls torch",
    ("vggtface/cli.py", "vggtface.batch.command"): "start-up: vggtface batch",
    ("vggtface/cli.py", "vggtface.evaluation"): "start-up: vggtface eval, --gt",
    ("vggtface/cli.py", "vggtface.export"): "start-up: vggtface inspect --export",
    ("vggtface/cli.py", "vggtface.inspection"): "start-up: vggtface inspect",
    ("vggtface/cli.py", "vggtface.report"): "start-up: vggtface report",
    ("vggtface/demo.py", "vggtface.synth"): "start-up: the demo's renderer (cli imports demo)",
    ("vggtface/demo.py", "vggtface.evaluation"): "start-up: the demo's errors (cli imports demo)",
}


def module_name(rel: Path) -> str:
    """The installed name of a source file (``plugins/x/y.py`` -> ``vggtface.plugins.x.y``)."""
    parts = list(rel.with_suffix("").parts)
    name = ".".join([TREES[parts[0]], *parts[1:]])
    return name.removesuffix(".__init__")


def _target(node: ast.ImportFrom, rel: Path) -> str:
    if node.level == 0:
        return node.module or ""
    package = module_name(rel).split(".")
    if rel.name != "__init__.py":
        package = package[:-1]
    package = package[: len(package) - node.level + 1]
    return ".".join(package + ([node.module] if node.module else []))


def function_level_project_imports(root: Path = ROOT) -> list[tuple[str, int, str]]:
    """(file relative to the repository, line, target module) of every import of a project
    module that sits inside a function body."""
    found = set()
    for tree in TREES:
        for path in sorted((root / tree).rglob("*.py")):
            rel = path.relative_to(root)
            for fn in ast.walk(ast.parse(path.read_text(), str(path))):
                if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                for node in ast.walk(fn):
                    if isinstance(node, ast.ImportFrom):
                        targets = [_target(node, rel)]
                    elif isinstance(node, ast.Import):
                        targets = [a.name for a in node.names]
                    else:
                        continue
                    for t in targets:
                        if t.split(".")[0] == "vggtface":
                            found.add((rel.as_posix(), node.lineno, t))
    return sorted(found)


def test_the_walk_finds_relative_and_absolute_imports_in_functions(tmp_path):
    (tmp_path / "plugins" / "demo").mkdir(parents=True)
    (tmp_path / "vggtface").mkdir()
    (tmp_path / "stages").mkdir()
    (tmp_path / "plugins" / "demo" / "mod.py").write_text(
        "from vggtface.errors import UserError\n"
        "import numpy\n"
        "def f():\n    from .sibling import g\n    import torch\n    return g\n"
        "class C:\n    def m(self):\n        from ..other import h\n        import vggtface.geometry\n"
    )
    found = function_level_project_imports(tmp_path)
    assert found == [
        ("plugins/demo/mod.py", 4, "vggtface.plugins.demo.sibling"),
        ("plugins/demo/mod.py", 9, "vggtface.plugins.other"),
        ("plugins/demo/mod.py", 10, "vggtface.geometry"),
    ]


def test_function_level_imports_of_project_modules_are_only_the_allowed_ones():
    found = function_level_project_imports()
    bad = [f"{f}:{line} imports {t}" for f, line, t in found if (f, t) not in ALLOWED]
    assert not bad, (
        "import these light project modules at module top (or, for a heavy or cyclic one, add it to "
        "ALLOWED in tests/test_imports_layout.py with the reason):\n" + "\n".join(bad)
    )
    stale = sorted(set(ALLOWED) - {(f, t) for f, _, t in found})
    assert not stale, f"these ALLOWED entries are no longer function-level imports; remove them: {stale}"


def test_the_allowed_heavy_targets_do_pull_a_heavy_package():
    heavy = sorted({t for (_, t), why in ALLOWED.items() if why.startswith("pulls ")})
    probe = (
        "import importlib, json, sys\n"
        f"out = {{}}\nfor m in {heavy!r}:\n    importlib.import_module(m)\n"
        f"    out[m] = [h for h in {HEAVY!r} if h in sys.modules]\n"
        "print(json.dumps(out))"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    pulled = json.loads(proc.stdout.strip().splitlines()[-1])
    for (f, t), why in ALLOWED.items():
        if why.startswith("pulls "):
            assert why.removeprefix("pulls ") in pulled[t], (
                f"{f}: {t} is allowed as heavy ({why}) but imports only {pulled[t]}"
            )


def test_the_allowed_cycles_are_cycles():
    """A 'cycle' entry holds only while the target imports the importing module at its top."""
    by_name = {module_name(p.relative_to(ROOT)): p for tree in TREES for p in (ROOT / tree).rglob("*.py")}
    for (f, t), why in ALLOWED.items():
        if not why.startswith("cycle"):
            continue
        me = module_name(Path(f))
        tree = ast.parse(by_name[t].read_text())
        tops = {_target(n, by_name[t].relative_to(ROOT)) for n in tree.body if isinstance(n, ast.ImportFrom)}
        tops |= {a.name for n in tree.body if isinstance(n, ast.Import) for a in n.names}
        assert me in tops, (
            f"{f} imports {t} in a function for a cycle, but {t} no longer imports {me} at its top: move it up"
        )


def test_the_start_up_targets_stay_out_of_the_cli_import():
    """A ``start-up:`` entry holds only while ``import vggtface.cli`` does not import its target
    (some other top-level import would make the function-level one pointless)."""
    targets = sorted(
        {t for (f, t), why in ALLOWED.items() if why.startswith("start-up:") and not f.startswith("vggtface/bench/")}
    )
    probe = f"import json, sys\nimport vggtface.cli\nprint(json.dumps([m for m in {targets!r} if m in sys.modules]))"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []
