"""The layer rule, checked on every import of the project's modules (top-level and inside functions).

- core (``vggtface/`` but its benches) never imports a plugin module or a bench: it reaches
  plugins only through the registry's entry points, and the CLI finds the benches the same way;
- the stage contracts (``stages/``) import only :mod:`vggtface.contracts` and each other;
- a plugin family (``plugins/<family>/``, and the example package) imports core and the stage
  contracts, never another family (but the shared families in :data:`SHARED`), and never the
  runner or its front ends (:data:`RUNNER`): what another stage chose reaches it as ``others``;
- a bench (``vggtface/bench/``) is a tool beside the runner: it runs the pipeline through it and
  takes plugins by name from the registry; it imports a plugin module only to reach what no
  plugin's ``run`` shows (a network with random weights, a solver's problem, the baker on true
  cameras), each such import listed in :data:`BENCH_INTERNALS` with its reason;
- no import cycle among the project's modules.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

from tests.test_imports_layout import ROOT

TREES = {
    "vggtface": "vggtface",
    "plugins": "vggtface.plugins",
    "stages": "vggtface.stages",
    "examples/median-fusion-plugin/vggtface_median_fusion": "vggtface_median_fusion",
}
"""Source folder -> the installed package it becomes."""

SHARED: dict[str, tuple[tuple[str, ...], str]] = {}
"""A plugin family other families may import: family -> (the importing families, the reason).
Empty: what two families share lives in core (``vggtface/masks/`` for the uv plugins' face masks)."""

RUNNER = (
    "vggtface.pipeline",
    "vggtface.registry",
    "vggtface.suggestions",
    "vggtface.config",
    "vggtface.artifacts",
    "vggtface.api",
    "vggtface.cli",
    "vggtface.__main__",
    "vggtface.demo",
    "vggtface.batch",
    "vggtface.bench",
    "vggtface.report",
    "vggtface.inspection",
    "vggtface.export",
)
"""The runner, the store and the commands' front ends: no plugin imports them (or a module below them)."""

BENCH_INTERNALS: dict[tuple[str, str], str] = {
    (
        "vggtface/bench/synthetic.py",
        "vggtface.plugins.solve.problem",
    ): "the SolveProblem every solver is benched on (read from the stores, changed per case) and the reference's gate",
    (
        "vggtface/bench/synthetic.py",
        "vggtface.plugins.solve.laplacian",
    ): "the template's vertex adjacency, for the 1-ring groups",
    (
        "vggtface/bench/synthetic.py",
        "vggtface.plugins.mesh.quality",
    ): "the mesh stage's fold warning, counted on every benched solve's points",
    ("vggtface/bench/vggt.py", "vggtface.plugins.vggt.config"): "the network's presets, measured one by one",
    (
        "vggtface/bench/vggt.py",
        "vggtface.plugins.vggt.model",
    ): "the network built with random weights (no checkpoint), timed",
    ("vggtface/bench/batch.py", "vggtface.plugins.vggt.config"): "the tiny preset of the stand-in checkpoint",
    (
        "vggtface/bench/batch.py",
        "vggtface.plugins.vggt.model",
    ): "a tiny random-weight VGGT checkpoint standing in for the GPU stage",
    (
        "vggtface/bench/models.py",
        "vggtface.plugins.vggt.config",
    ): "the released 1B layout's preset, built with random weights",
    (
        "vggtface/bench/models.py",
        "vggtface.plugins.vggt.model",
    ): "the VGGT network at released size with random weights, written as a checkpoint",
    (
        "vggtface/bench/models.py",
        "vggtface.plugins.pixel3dmm.spec",
    ): "the Pixel3DMM base configuration's network layout",
    (
        "vggtface/bench/models.py",
        "vggtface.plugins.pixel3dmm.network",
    ): "the Pixel3DMM network at released size with random weights, written as a checkpoint",
    (
        "vggtface/bench/uv_precision.py",
        "vggtface.plugins.pixel3dmm.ensemble",
    ): "predict_uv under each autocast precision against float32",
    (
        "vggtface/bench/uv_precision.py",
        "vggtface.plugins.pixel3dmm.loader",
    ): "the recorded tiny network, or the base one built from its config",
    (
        "vggtface/bench/uv_precision.py",
        "vggtface.plugins.pixel3dmm.preprocess",
    ): "the network input exactly as the uv stage makes it",
    ("vggtface/bench/uv_precision.py", "vggtface.plugins.pixel3dmm.spec"): "the base configuration's network layout",
    (
        "vggtface/bench/uv_precision.py",
        "vggtface.plugins.pixel3dmm.network",
    ): "the base network with seeded random weights",
    (
        "vggtface/bench/texture_report.py",
        "vggtface.plugins.texture.bake",
    ): "the baker on the true cameras and a known texture (its PSNR), which the texture stage's run does not take",
}
"""(bench file, plugin module) -> why the bench reaches inside the plugin."""


@dataclass(frozen=True)
class Edge:
    source: str  # importing module
    target: str  # imported project module
    file: str  # the importing file, relative to the repository
    line: int


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Installed module name -> source file, for every module of :data:`TREES` under ``root``."""
    out = {}
    for folder, package in TREES.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            out[".".join([package, *parts]).removesuffix(".__init__")] = path
    return out


def imports(root: Path = ROOT) -> list[Edge]:
    """Every import of a project module by a project module, anywhere in the file; ``from P import
    name`` counts as an import of ``P.name`` when that is a module."""
    mods = modules(root)
    edges = set()
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        rel = path.relative_to(root).as_posix()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in mods:  # `import a.b.c` of a non-module attribute: its module
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges.add(Edge(name, target, rel, node.lineno))
    return sorted(edges, key=lambda e: (e.file, e.line, e.target))


def layer(module: str) -> str:
    """``core``, ``bench``, ``stages``, ``plugins`` (the package root) or ``plugin:<family>``."""
    if module == "vggtface_median_fusion" or module.startswith("vggtface_median_fusion."):
        return "plugin:example-median-fusion"
    if module.startswith("vggtface.plugins."):
        return "plugin:" + module.split(".")[2]
    if module == "vggtface.plugins":
        return "plugins"
    if module == "vggtface.stages" or module.startswith("vggtface.stages."):
        return "stages"
    if module == "vggtface.bench" or module.startswith("vggtface.bench."):
        return "bench"
    return "core"


def _within(module: str, packages: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def wrong_way(edges: list[Edge]) -> list[str]:
    """One line per import that breaks the layer rule (module doc)."""
    bad = []
    for e in edges:
        src, dst = layer(e.source), layer(e.target)
        where = f"{e.file}:{e.line} imports {e.target}"
        if src == "core" and dst in ("bench", "plugins") or src == "core" and dst.startswith("plugin:"):
            bad.append(f"{where}: core never imports a plugin or a bench (use the registry)")
        elif src == "stages" and not (dst == "stages" or e.target == "vggtface.contracts"):
            bad.append(f"{where}: a stage contract imports only vggtface.contracts and other contracts")
        elif src.startswith("plugin:"):
            family, other = src.split(":")[1], dst.split(":")[1] if dst.startswith("plugin:") else None
            if other and other != family and family not in SHARED.get(other, ((), ""))[0]:
                bad.append(
                    f"{where}: the {family} plugins never import another family ({other}); "
                    "move what both need into core"
                )
            elif _within(e.target, RUNNER):
                bad.append(
                    f"{where}: a plugin never imports the runner or its front ends; "
                    "what other stages chose comes as `others`"
                )
        elif src == "bench" and dst.startswith("plugin:") and (e.file, e.target) not in BENCH_INTERNALS:
            bad.append(
                f"{where}: a bench takes plugins from the registry "
                "(or lists this import in BENCH_INTERNALS with the reason)"
            )
    return bad


def cycles(edges: list[Edge]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.source, set()).add(e.target)
        graph.setdefault(e.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out = []

    def visit(v: str) -> None:  # iterative depth-first search: no recursion limit on a deep chain
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = len(index)
        stack.append(v)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop()
                    comp.append(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_import_points_the_wrong_way():
    bad = wrong_way(imports())
    assert not bad, "imports against the layer rule (tests/test_layers.py):\n" + "\n".join(bad)


def test_no_import_cycle_among_the_projects_modules():
    assert cycles(imports()) == []


def test_every_listed_exception_is_still_needed():
    edges = imports()
    used = {(e.file, e.target) for e in edges}
    assert not sorted(set(BENCH_INTERNALS) - used), "BENCH_INTERNALS lists imports no bench makes any more: remove them"
    for family, (importers, _) in SHARED.items():
        for importer in importers:
            assert any(
                layer(e.source) == f"plugin:{importer}" and layer(e.target) == f"plugin:{family}" for e in edges
            ), f"the {importer} plugins no longer import {family}: remove them from SHARED"
    assert all(why for why in BENCH_INTERNALS.values()) and all(why for _, why in SHARED.values())


def _tree(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_check_finds_each_kind_of_wrong_import_and_a_cycle(tmp_path):
    """The checker on a tree made for it: one import of each forbidden kind, each reported once."""
    _tree(
        tmp_path,
        {
            "vggtface/__init__.py": "",
            "vggtface/contracts.py": "",
            "vggtface/pipeline.py": "from vggtface.plugins.fusion import mean\n",  # core -> plugin
            "vggtface/geometry.py": "def f():\n    from vggtface import helpers\n",  # geometry <-> helpers: a cycle
            "vggtface/helpers.py": "import vggtface.geometry\n",
            "vggtface/bench/__init__.py": "",
            "vggtface/bench/solvers.py": (
                "from vggtface.plugins.solve.problem import SolveProblem\nfrom vggtface.registry import load\n"
            ),
            "vggtface/registry.py": "",
            "stages/__init__.py": "from vggtface.contracts import X\nfrom . import solve\n",
            "stages/solve.py": "from vggtface.geometry import f\n",  # a contract importing more than contracts
            "plugins/__init__.py": "",
            "plugins/fusion/__init__.py": "",
            "plugins/fusion/mean.py": "from vggtface.geometry import f\nfrom vggtface.stages import solve\n",  # allowed
            "plugins/solve/__init__.py": "",
            "plugins/solve/problem.py": "from ..fusion.mean import x\n",  # another family (relative)
            "plugins/solve/start.py": "def g():\n    from vggtface.pipeline import fingerprint\n",  # the runner
            "vggtface/masks/__init__.py": "",
            "plugins/pixel3dmm/__init__.py": "from vggtface.masks import choose\n",  # core: allowed
            "vggtface/masks/choose.py": "",
            "examples/median-fusion-plugin/vggtface_median_fusion/__init__.py": (
                "from vggtface.plugins.fusion.mean import y\n"
            ),
        },
    )
    edges = imports(tmp_path)
    bad = wrong_way(edges)
    assert sorted(line.split(":")[0] for line in bad) == sorted(
        [
            "vggtface/pipeline.py",
            "vggtface/bench/solvers.py",
            "stages/solve.py",
            "plugins/solve/problem.py",
            "plugins/solve/start.py",
            "examples/median-fusion-plugin/vggtface_median_fusion/__init__.py",
        ]
    ), bad
    assert any(
        "plugins/solve/problem.py:1 imports vggtface.plugins.fusion.mean: the solve plugins never import another family"
        in b
        for b in bad
    )
    assert cycles(edges) == [["vggtface.geometry", "vggtface.helpers"]]
