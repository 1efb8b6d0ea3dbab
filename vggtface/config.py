"""Pipeline configuration: which plugin runs each stage and with which params.

A configuration is a mapping ``stage -> {"plugin": name, param: value, ...}``. It comes from
(later wins): the defaults (``vggtface.stages.DEFAULT_PLUGINS``), a TOML file, and
``--set`` overrides::

    # cfg.toml
    solve = "ceres-ba"          # shorthand: the plugin only
    [tracks]
    k = 5
    [geometry]
    plugin = "npz"
    path = "cams.npz"

    --set solve=ceres-topba --set solve.lam=0.5 --set tracks.percentile=60

Choosing another plugin for a stage drops the params given for the previous plugin of that
stage, so a parameter is never silently carried to a plugin that does not have it.
"""

from __future__ import annotations

import copy
import json
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping

from vggtface.errors import UserError
from vggtface.stages import DEFAULT_PLUGINS, ORDER

StageConfig = dict[str, Any]
Config = dict[str, StageConfig]


def defaults() -> Config:
    return {stage: {"plugin": plugin} for stage, plugin in DEFAULT_PLUGINS.items()}


def parse_value(text: str) -> Any:
    """``--set`` values: JSON (numbers, true/false, null, lists, quoted strings), else the raw text."""
    try:
        return json.loads(text)
    except ValueError:
        low = text.strip().lower()
        if low in ("true", "false"):
            return low == "true"
        return text


def _normalise(raw: Mapping[str, Any], source: str) -> Config:
    stages = ORDER
    out: Config = {}
    for stage, value in raw.items():
        if stage not in stages:
            raise UserError(f"Unknown stage '{stage}' in {source}; stages are: {', '.join(stages)}.")
        if isinstance(value, str):
            out[stage] = {"plugin": value}
        elif isinstance(value, Mapping):
            out[stage] = dict(value)
        else:
            raise UserError(f"The entry '{stage}' in {source} must be a plugin name or a table of params.")
    return out


def load_toml(path: str | Path) -> Config:
    """Read a TOML configuration file; errors name the file."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"Config file {p} is a directory; pass a TOML file to --config.")
    if not p.is_file():
        raise UserError(f"Config file {p} does not exist; pass an existing TOML file to --config.")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"Config file {p} is not valid TOML ({exc}).") from None
    except OSError as exc:
        raise UserError(f"Config file {p} cannot be read ({exc.strerror or exc}); check its permissions.") from None
    return _normalise(raw, str(p))


def parse_overrides(items: Iterable[str]) -> Config:
    """``stage=plugin`` and ``stage.param=value`` strings into a partial configuration."""
    stages = ORDER
    out: Config = {}
    for item in items:
        if "=" not in item:
            raise UserError(f"--set '{item}' must look like stage=plugin or stage.param=value.")
        key, value = item.split("=", 1)
        key = key.strip()
        stage, dot, param = key.partition(".")
        if stage not in stages:
            raise UserError(f"--set '{item}': unknown stage '{stage}'; stages are: {', '.join(stages)}.")
        param = param.strip()
        if dot and not param:
            raise UserError(f"--set '{item}' names no parameter after '{stage}.'; "
                            f"write {stage}=PLUGIN or {stage}.PARAM=VALUE.")
        entry = out.setdefault(stage, {})
        if not param or param == "plugin":
            if not value.strip():
                raise UserError(f"--set '{item}' names no plugin; "
                                f"write {stage}=PLUGIN (`vggtface plugins {stage}` lists them).")
            if entry.get("plugin") not in (None, value):
                entry.clear()
            entry["plugin"] = value.strip()
        else:
            entry[param] = parse_value(value)
    return out


def merge(base: Mapping[str, StageConfig], *layers: Mapping[str, StageConfig]) -> Config:
    """Layer configurations; a layer that switches a stage's plugin replaces its params."""
    out: Config = copy.deepcopy(dict(base))
    for layer in layers:
        for stage, entry in layer.items():
            current = out.setdefault(stage, {})
            new_plugin = entry.get("plugin")
            if new_plugin is not None and new_plugin != current.get("plugin"):
                current = {"plugin": new_plugin}
                out[stage] = current
            current.update({k: v for k, v in entry.items() if k != "plugin"})
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        items = (f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in value.items() if v is not None)
        return "{" + ", ".join(items) + "}"
    raise UserError(f"The configuration value {value!r} cannot be written as TOML.")


def to_toml(config: Mapping[str, Mapping[str, Any]]) -> str:
    """A configuration as TOML that :func:`load_toml` (``--config``) reads back to the same
    mapping; a ``None`` value (no TOML null) is written as a comment and takes the default."""
    lines: list[str] = []
    for stage, entry in config.items():
        lines.append(f"[{stage}]")
        for key, value in entry.items():
            if value is None:
                lines.append(f"# {key}: none (the default applies)")
            else:
                lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)
