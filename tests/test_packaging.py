"""pyproject.toml against the tree: every package folder listed in ``packages``, every entry point
naming a class of its stage and name, the installed entry points the same as pyproject's (else:
``pip install -e .``), one version."""

from __future__ import annotations

import tomllib
from importlib import import_module
from importlib.metadata import distribution

import vggtface
from tests.helpers import PROJECT_ROOT

PYPROJECT = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())


def _package_folders() -> set[str]:
    """Installed names of the folders with an ``__init__.py`` under the mapped source folders."""
    mapping = PYPROJECT["tool"]["setuptools"]["package-dir"]
    out = set()
    for package, folder in mapping.items():
        root = PROJECT_ROOT / folder
        for init in root.rglob("__init__.py"):
            rel = init.parent.relative_to(root).parts
            out.add(".".join([package, *rel]))
    return out


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    missing, stale = sorted(_package_folders() - listed), sorted(listed - _package_folders())
    assert not missing, (
        f"add these to [tool.setuptools] packages in pyproject.toml (a wheel leaves them out otherwise): {missing}"
    )
    assert not stale, f"pyproject.toml lists packages that have no folder: {stale}"


def test_every_plugin_entry_point_names_a_class_of_its_stage_and_name():
    for group, eps in PYPROJECT["project"]["entry-points"].items():
        if group == "vggtface.bench":
            continue
        stage = group.removeprefix("vggtface.")
        for name, target in eps.items():
            module, _, attr = target.partition(":")
            cls = getattr(import_module(module), attr)
            assert (cls.stage, cls.name) == (stage, name), (
                f"{group} {name} = {target}: the class says {cls.stage} {cls.name}"
            )


def test_the_installed_entry_points_are_pyprojects():
    installed = {
        (ep.group, ep.name, ep.value)
        for ep in distribution("vggtface").entry_points
        if ep.group.startswith("vggtface.")
    }
    declared = {(g, n, v) for g, eps in PYPROJECT["project"]["entry-points"].items() for n, v in eps.items()}
    assert installed == declared, (
        "the installed entry points differ from pyproject.toml's: run `pip install -e .` again "
        f"(missing: {sorted(declared - installed)}, stale: {sorted(installed - declared)})"
    )


def test_one_version():
    assert vggtface.__version__ == PYPROJECT["project"]["version"] == distribution("vggtface").version
