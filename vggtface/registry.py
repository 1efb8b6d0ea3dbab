"""Plugin registry: entry points, one group per stage (``vggtface.<stage>``).

Entry points resolve to light plugin classes; loading one imports only its module, never
torch or model code. Tests and notebooks may also :func:`register` a class in-process.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any, Mapping

from pydantic import ValidationError

from vggtface.errors import UserError
from vggtface.plugin import Params, Plugin

GROUP_PREFIX = "vggtface."
_LOCAL: dict[tuple[str, str], type[Plugin]] = {}


def register(stage: str, name: str, cls: type[Plugin]) -> None:
    """Register a plugin class in this process (takes precedence over entry points)."""
    _LOCAL[(stage, name)] = cls


_SCANNED = None  # every installed entry point, read once (importlib.metadata.EntryPoints)


def _entry_points(stage: str) -> dict[str, EntryPoint]:
    """The installed entry points of ``stage``: the distributions are scanned once per process
    (about 10 ms a scan, and a run resolves each stage several times); :func:`rescan` forgets it."""
    global _SCANNED
    if _SCANNED is None:
        _SCANNED = entry_points()
    return {ep.name: ep for ep in _SCANNED.select(group=GROUP_PREFIX + stage)}


def rescan() -> None:
    """Scan the installed distributions again at the next lookup (after a ``pip install`` in this process)."""
    global _SCANNED
    _SCANNED = None


def names(stage: str) -> list[str]:
    """Every plugin name installed or registered for ``stage``, sorted."""
    local = {n for (s, n) in _LOCAL if s == stage}
    return sorted(set(_entry_points(stage)) | local)


@dataclass
class PluginInfo:
    stage: str
    name: str
    target: str
    cls: type[Plugin] | None
    error: str | None


def describe(stage: str) -> list[PluginInfo]:
    """Every plugin of ``stage`` with its class, or the reason it could not be imported."""
    out = []
    eps = _entry_points(stage)
    for name in names(stage):
        if (stage, name) in _LOCAL:
            cls = _LOCAL[(stage, name)]
            out.append(PluginInfo(stage, name, f"{cls.__module__}:{cls.__qualname__}", cls, None))
            continue
        ep = eps[name]
        try:
            cls = ep.load()
            out.append(PluginInfo(stage, name, ep.value, cls, None))
        except Exception as exc:  # a broken third-party plugin must not break the listing
            out.append(PluginInfo(stage, name, ep.value, None, f"{type(exc).__name__}: {exc}"))
    return out


def load(stage: str, name: str) -> Plugin:
    """An instance of plugin ``name`` of ``stage``; a UserError names the choices otherwise."""
    if (stage, name) in _LOCAL:
        return _LOCAL[(stage, name)]()
    eps = _entry_points(stage)
    if name not in eps:
        choices = ", ".join(names(stage)) or "none installed"
        raise UserError(f"Unknown {stage} plugin '{name}'; installed {stage} plugins: {choices}.")
    try:
        cls = eps[name].load()
    except Exception as exc:
        raise UserError(
            f"The {stage} plugin '{name}' ({eps[name].value}) could not be imported ({type(exc).__name__}: {exc}); reinstall the package that provides it."
        ) from None
    return cls()


def _format_validation(stage: str, plugin: Plugin, err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first.get("loc", ())) or "?"
    fields = sorted(plugin.Params.model_fields)
    if first.get("type") == "extra_forbidden":
        return (
            f"Unknown parameter {stage}.{loc} for the {stage} plugin '{plugin.name}'; "
            f"its parameters are: {', '.join(fields) or 'none'}."
        )
    msg = str(first.get("msg", "invalid"))
    if not first.get("loc"):  # a rule over several parameters: its message names them
        return f"Invalid parameters for the {stage} plugin '{plugin.name}': {msg.removeprefix('Value error, ')}."
    given = first.get("input")
    return f"Invalid value {given!r} for {stage}.{loc} (plugin '{plugin.name}'): {msg}."


def make_params(stage: str, plugin: Plugin, values: Mapping[str, Any]) -> Params:
    """Validate ``values`` into the plugin's params model; errors name the parameter."""
    try:
        return plugin.Params(**dict(values))
    except ValidationError as err:
        raise UserError(_format_validation(stage, plugin, err)) from None
