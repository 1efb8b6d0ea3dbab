"""Oracle geometry and UV plugins: a synthetic capture's ground truth through a seeded noise model.

They stand in for VGGT (``geometry=oracle``) and Pixel3DMM (``uv=oracle``) on folders written
by ``vggtface synth`` (or :func:`vggtface.synth.write_capture`): they read
``<capture>/synthetic.npz`` and return what the backbone / UV network would report at the
chosen noise level (model and magnitudes: :mod:`vggtface.synth.noise`). The capture folder is
``capture`` when given, else the folder the frames stage read (``vggtface run CAPTURE``).
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Literal

from pydantic import Field

from vggtface.identity import file_sha256
from vggtface.errors import UserError
from vggtface.pipeline import ResolvedStage, fingerprint
from vggtface.plugin import Inputs, Params, Plugin, Result
from vggtface.registry import load
from vggtface.synth import geometry_observation, load_capture, uv_observation

Level = Literal["none", "low", "typical", "hard", "stress"]


class OracleParams(Params):
    level: Level = Field("typical", description="Noise level: none (exact), low, typical, hard, stress (large independent per-view errors).")
    seed: int = Field(0, ge=0, description="Seed of the noise (with the capture's own seed).")
    capture: str | None = Field(None, description="Folder with synthetic.npz (default: the folder the frames stage read).")


def _capture_folder(inputs: Inputs, params: OracleParams) -> Path:
    if params.capture:
        folder = Path(params.capture).expanduser()
    else:
        frames = inputs.get("frames")
        given = (getattr(frames, "attrs", None) or {}).get("input") if frames is not None else None
        if isinstance(given, (list, tuple)):
            given = str(Path(given[0]).parent) if given else None
        if not given:
            raise UserError("The oracle plugins need a synthetic capture: run on a folder written by `vggtface synth`, or set capture=FOLDER.")
        folder = Path(str(given)).expanduser()
        if folder.is_file():
            folder = folder.parent
    if not (folder / "synthetic.npz").is_file():
        raise UserError(f"{folder / 'synthetic.npz'} does not exist: the oracle plugins need a folder written by `vggtface synth` (set capture=FOLDER).")
    return folder


def _changed(config: dict) -> dict:
    """The params of a template config (plugin + params) that are not location params and
    differ from the plugin's defaults (all of them if the plugin is not installed)."""
    params = {k: v for k, v in config.items() if k != "plugin"}
    try:
        plugin = load("template", str(config.get("plugin")))
        default = plugin.Params().model_dump(mode="json")
    except (UserError, ValueError):
        return params
    return {k: v for k, v in params.items() if k not in plugin.location_params and default.get(k, object()) != v}


def _load(inputs: Inputs, params: OracleParams):
    folder = _capture_folder(inputs, params)
    try:
        capture = load_capture(folder, images=False)
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(f"{folder / 'synthetic.npz'} is not a readable synthetic capture ({exc}); write it again with `vggtface synth`.") from None
    frames = inputs.get("frames")
    if frames is not None:
        n = int(frames.shape("images")[0])
        if n != capture.views:
            raise UserError(
                f"The frames stage has {n} views but {folder / 'synthetic.npz'} has {capture.views}: run on the "
                "capture folder with all its views (frames.views or a selection changed the count)."
            )
    return folder, capture


def recorded_template(folder: str | Path) -> dict | None:
    """The template a capture folder was made with (``capture.json``'s ``template``:
    ``{"config": {...}, "fingerprint": ...}``), or None for an older capture (no ``template``
    recorded, or an empty one) or no capture; a capture.json that cannot be read as such is a UserError (its
    template check must not be skipped)."""
    import json

    path = Path(folder).expanduser() / "capture.json"
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        record = doc.get("template") or None if isinstance(doc, dict) else None  # {} or null: not recorded
        config = record.get("config", {}) if isinstance(record, dict) else None
        if record is not None and not (
            isinstance(record, dict) and isinstance(record.get("fingerprint"), str)
            and isinstance(config, dict) and isinstance(config.get("plugin", ""), str)
        ):
            raise ValueError("its 'template' entry is not {config, fingerprint}")
        if not isinstance(doc, dict):
            raise ValueError("it is not a JSON object")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserError(
            f"The capture file {path} is damaged ({exc}), so the template the capture was made with is unknown: "
            "write the capture again with `vggtface synth`."
        ) from None
    return record


def _planned_folder(params: OracleParams, others) -> str | None:
    """The capture folder a run will read: ``capture``, else the frames stage's input folder
    (the folder of a listed photo), from the run's choices (stage -> (plugin, params))."""
    folder = params.capture
    if not folder and "frames" in others:
        given = getattr(others["frames"][1], "input", None)
        folder = given[0] if isinstance(given, (list, tuple)) and given else given
        if folder and Path(str(folder)).expanduser().is_file():
            folder = str(Path(str(folder)).expanduser().parent)
    return str(folder) if folder else None


def _describe(config: dict) -> str:
    name = str(config.get("plugin", "?"))
    shown = _changed(config)
    return f"'{name}'" + (f" ({', '.join(f'{k}={v}' for k, v in sorted(shown.items()))})" if shown else "")


class _Oracle(Plugin):
    Params = OracleParams
    location_params = ("capture",)  # synthetic.npz enters the fingerprint by content (resources)
    version = "1"
    licence = "MIT (synthetic data)"

    def consistency(self, params: OracleParams, others) -> str | None:
        """The capture must have been made with the template this run uses (its ground truth
        and UV maps are that template's vertices): compare the template stage's fingerprint
        with the one ``vggtface synth`` recorded. Older captures (none recorded) pass."""
        folder = _planned_folder(params, others)
        if not folder or "template" not in others:
            return None
        record = recorded_template(str(folder))
        if record is None:
            return None
        plugin, tparams = others["template"]
        rs = ResolvedStage("template", plugin, tparams)
        made = dict(record.get("config") or {})
        try:
            current = fingerprint("template", rs, {}, dict(plugin.resources(tparams)))
        except UserError:  # its files are missing: the template stage reports that itself
            current = None
        if current == record["fingerprint"] or (current is None and made.get("plugin") == plugin.name):
            return None
        used = {"plugin": plugin.name, **rs.params_json}
        if _describe(made) == _describe(used):  # the same plugin and params: the template's files differ
            return (f"The synthetic capture {folder} was made with the template {_describe(made)} as this run, but its "
                    f"files had other contents or the plugin another version (its fingerprint was "
                    f"{record['fingerprint']}, this run's is {current}), so the oracle's ground truth would not "
                    f"match it: make the capture again "
                    f"with `vggtface synth`, or use the template files it was made with.")
        setting = "".join(f" --set template.{k}={v}" for k, v in _changed(made).items())
        return (f"The synthetic capture {folder} was made with the template {_describe(made)} "
                f"but this run uses the template {_describe(used)}, so the oracle's ground truth would not match it: "
                f"run with --set template={made.get('plugin', '?')}{setting}, or make the capture again with this template.")

    def resources(self, params: OracleParams) -> dict[str, str]:
        return self.resources_in(params, {})

    def resources_in(self, params: OracleParams, others) -> dict[str, str]:
        """synthetic.npz by content: of ``capture``, else of the folder the frames stage reads
        (the frames stage keys only its photos, so the ground truth enters here)."""
        folder = _planned_folder(params, others)
        if not folder or "://" in str(folder):
            return {}
        path = Path(str(folder)).expanduser() / "synthetic.npz"
        return {"capture": "sha256:" + file_sha256(path) if path.is_file() else "missing"}


class OracleGeometry(_Oracle):
    """Ground-truth cameras and depth of a synthetic capture with VGGT-like errors."""

    stage = "geometry"
    name = "oracle"
    summary = "synthetic capture's cameras and depth with a seeded VGGT-like noise model"

    def run(self, inputs: Inputs, params: OracleParams) -> Result:
        folder, capture = _load(inputs, params)
        arrays, info = geometry_observation(capture, params.level, params.seed, return_info=True)
        attrs = {"capture": str(folder), "level": params.level, "seed": params.seed,
                 "metres_per_unit": info["metres_per_unit"], "noise": {k: v for k, v in info.items() if k not in ("level", "seed", "metres_per_unit")}}
        return Result(arrays=arrays, attrs=attrs)


class OracleUV(_Oracle):
    """Ground-truth UV images and face masks of a synthetic capture with Pixel3DMM-like errors."""

    stage = "uv"
    name = "oracle"
    summary = "synthetic capture's UV maps and soft face masks with a seeded Pixel3DMM-like noise model"

    def run(self, inputs: Inputs, params: OracleParams) -> Result:
        folder, capture = _load(inputs, params)
        arrays = uv_observation(capture, params.level, params.seed)
        return Result(arrays=arrays, attrs={"capture": str(folder), "level": params.level, "seed": params.seed})
