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
    (about 10 ms a scan, and a run resolves each stage several times); :func:`rescan` forgets it.
    A name that two packages provide maps to the first; :func:`_rivals` lists all of them."""
    global _SCANNED
    if _SCANNED is None:
        _SCANNED = entry_points()
    out: dict[str, EntryPoint] = {}
    for ep in _SCANNED.select(group=GROUP_PREFIX + stage):
        out.setdefault(ep.name, ep)
    return out


def _package(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return getattr(dist, "name", None) or "an unknown package"


def _rivals(stage: str, name: str) -> list[EntryPoint]:
    """Every installed entry point named ``name`` in the stage's group, one per target; more
    than one means two packages claim the name."""
    _entry_points(stage)
    found: dict[str, EntryPoint] = {}
    for ep in _SCANNED.select(group=GROUP_PREFIX + stage, name=name):
        found.setdefault(ep.value, ep)
    return list(found.values())


def _clash(stage: str, name: str) -> str | None:
    """Why the plugin name ``name`` is ambiguous (two packages provide it), or None. A package
    cannot replace another's plugin under the same name: the fingerprint holds the name, not the
    code, so the other's cached stores would be reused for it."""
    rivals = _rivals(stage, name)
    if len(rivals) < 2:
        return None
    listed = "; ".join(f"{_package(ep)}: {ep.value}" for ep in rivals)
    builtin = next((ep for ep in rivals if _package(ep) == "vggtface"), None)
    others = ", ".join(sorted({_package(ep) for ep in rivals if ep is not builtin}))
    if builtin is not None:
        return (f"The {stage} plugin name '{name}' is the built-in's and also taken by the package {others} "
                f"({listed}); a plugin cannot replace a built-in: give its entry point another name, "
                f"or uninstall {others}.")
    return (f"The {stage} plugin name '{name}' is taken by two packages ({listed}); "
            f"give one entry point another name, or uninstall one of {others}.")


def _lacks(stage: str, name: str, ep: EntryPoint, cls: Any) -> str | None:
    """What an entry point's class lacks to be a plugin, as a sentence, or None."""
    where = f"The {stage} plugin '{name}' ({ep.value}, from {_package(ep)})"
    if not isinstance(cls, type):
        return f"{where} is not a class; point the entry point at a subclass of vggtface.plugin.Plugin."
    missing = [a for a in ("summary", "version", "Params", "run") if not hasattr(cls, a)]
    if missing:
        listed = ", ".join(missing[:-1]) + " and " + missing[-1] if len(missing) > 1 else missing[0]
        return (f"{where} lacks {listed}; make it a subclass of vggtface.plugin.Plugin "
                f"with a summary, a version and a Params model.")
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, Params)):
        return (f"{where} has a Params that is not a subclass of vggtface.plugin.Params; "
                f"derive its params model from it.")
    declared = getattr(cls, "name", "")
    if declared != name:
        return (f"{where} declares the name '{declared}' but is installed as '{name}' (the name enters the "
                f"fingerprint); set its name = \"{name}\" or rename the entry point.")
    return None


def third_party_owner(tb) -> str | None:
    """The package (not vggtface) whose plugin module raised in traceback ``tb``, or None: the
    deepest frame in a module that an installed ``vggtface.*`` entry point of another
    distribution points into."""
    global _SCANNED
    if _SCANNED is None:
        _SCANNED = entry_points()
    owners = {ep.module.split(".")[0]: _package(ep)
              for group in _SCANNED.groups if group.startswith(GROUP_PREFIX)
              for ep in _SCANNED.select(group=group) if _package(ep) != "vggtface"}
    found = None
    while tb is not None:
        top = str(tb.tb_frame.f_globals.get("__name__", "")).split(".")[0]
        if top in owners:
            found = owners[top]
        tb = tb.tb_next
    return found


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
        clash = _clash(stage, name)
        if clash:
            out.append(PluginInfo(stage, name, ep.value, None, clash))
            continue
        try:
            cls = ep.load()
        except Exception as exc:  # a broken third-party plugin must not break the listing
            out.append(PluginInfo(stage, name, ep.value, None, f"{type(exc).__name__}: {exc}"))
            continue
        why = _lacks(stage, name, ep, cls)
        out.append(PluginInfo(stage, name, ep.value, None if why else cls, why))
    return out


def load(stage: str, name: str) -> Plugin:
    """An instance of plugin ``name`` of ``stage``; a UserError names the choices otherwise."""
    if (stage, name) in _LOCAL:
        return _LOCAL[(stage, name)]()
    eps = _entry_points(stage)
    if name not in eps:
        choices = ", ".join(names(stage)) or "none installed"
        raise UserError(f"Unknown {stage} plugin '{name}'; installed {stage} plugins: {choices}.")
    clash = _clash(stage, name)
    if clash:
        raise UserError(clash)
    try:
        cls = eps[name].load()
    except Exception as exc:
        raise UserError(
            f"The {stage} plugin '{name}' ({eps[name].value}) could not be imported ({type(exc).__name__}: {exc}); "
            "reinstall the package that provides it."
        ) from None
    why = _lacks(stage, name, eps[name], cls)
    if why:
        raise UserError(why)
    return cls()


def _shown(value: Any) -> str:
    """A parameter value as the user wrote it in TOML or ``--set`` (``true``, not ``True``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


class ParamsError(UserError):
    """Invalid params of one stage; ``param`` names the parameter at fault (``solve.lam``), or
    is None for a rule over several parameters; ``unknown``: the plugin has no such parameter."""

    def __init__(self, message: str, param: str | None = None, unknown: bool = False):
        super().__init__(message)
        self.param = param
        self.unknown = unknown


def _format_validation(stage: str, plugin: Plugin, err: ValidationError) -> tuple[str, str | None]:
    """(one sentence, the parameter ``stage.name`` it is about or None)."""
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first.get("loc", ())) or "?"
    fields = sorted(plugin.Params.model_fields)
    if first.get("type") == "extra_forbidden":
        return (
            f"Unknown parameter {stage}.{loc} for the {stage} plugin '{plugin.name}'; "
            f"its parameters are: {', '.join(fields) or 'none'}."
        ), f"{stage}.{loc}"
    msg = str(first.get("msg", "invalid"))
    ctx = first.get("ctx") or {}
    if first.get("type") in ("vggtface_bool", "vggtface_number") and "field" in ctx:
        name = f"{stage}.{ctx['field']}"
        return f"Invalid value {_shown(ctx.get('value'))} for {name} (plugin '{plugin.name}'): {msg}.", name
    if not first.get("loc"):  # a rule over several parameters: its message names them
        return f"Invalid parameters for the {stage} plugin '{plugin.name}': {msg.removeprefix('Value error, ')}.", None
    given = first.get("input")
    reason = msg.removeprefix("Value error, ")
    message = f"Invalid value {_shown(given)} for {stage}.{loc} (plugin '{plugin.name}'): {reason}."
    return message, f"{stage}.{first['loc'][0]}"


def make_params(stage: str, plugin: Plugin, values: Mapping[str, Any]) -> Params:
    """Validate ``values`` into the plugin's params model; errors (:class:`ParamsError`) name the parameter."""
    try:
        return plugin.Params(**dict(values))
    except ValidationError as err:
        message, param = _format_validation(stage, plugin, err)
        raise ParamsError(message, param, unknown=err.errors()[0].get("type") == "extra_forbidden") from None
