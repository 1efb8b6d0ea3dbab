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
from vggtface.plugin import Inputs, Params, Plugin, Result
from vggtface.synth import geometry_observation, load_capture, uv_observation

Level = Literal["none", "low", "typical", "hard", "stress"]


class OracleParams(Params):
    level: Level = Field(
        "typical",
        description="Noise level: none (exact), low, typical, hard, stress (large independent per-view errors).",
    )
    seed: int = Field(0, ge=0, description="Seed of the noise (with the capture's own seed).")
    capture: str | None = Field(
        None, description="Folder with synthetic.npz (default: the folder the frames stage read)."
    )


class OracleGeometryParams(OracleParams):
    scene_warp: bool = Field(
        True,
        description="The level's scene warp (its stretch and smooth bumps: one distortion of the scene shared by every "
        "view's depth map and camera); false leaves it out and keeps every other error, to measure what it costs.",
    )


def _capture_folder(inputs: Inputs, params: OracleParams) -> Path:
    if params.capture:
        folder = Path(params.capture).expanduser()
    else:
        frames = inputs.get("frames")
        given = (getattr(frames, "attrs", None) or {}).get("input") if frames is not None else None
        if isinstance(given, (list, tuple)):
            given = str(Path(given[0]).parent) if given else None
        if not given:
            raise UserError(
                "The oracle plugins need a synthetic capture: run on a folder written by `vggtface synth`, or set "
                "capture=FOLDER."
            )
        folder = Path(str(given)).expanduser()
        if folder.is_file():
            folder = folder.parent
    if not (folder / "synthetic.npz").is_file():
        raise UserError(
            f"{folder / 'synthetic.npz'} does not exist: the oracle plugins need a folder written by `vggtface synth` "
            "(set capture=FOLDER)."
        )
    return folder


def _load(inputs: Inputs, params: OracleParams):
    folder = _capture_folder(inputs, params)
    try:
        capture = load_capture(folder, images=False)
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(
            f"{folder / 'synthetic.npz'} is not a readable synthetic capture ({exc}); write it again with `vggtface "
            "synth`."
        ) from None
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
    ``{"config": {"plugin": ..., every param}, "identity": Plugin.identity}``; a capture written
    before the identity was recorded has a ``fingerprint`` instead), or None for an older capture
    (no ``template`` recorded, or an empty one) or no capture; a capture.json that cannot be read
    as such is a UserError (its template check must not be skipped)."""
    import json

    path = Path(folder).expanduser() / "capture.json"
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        record = doc.get("template") or None if isinstance(doc, dict) else None  # {} or null: not recorded
        config = record.get("config", {}) if isinstance(record, dict) else None
        identity = record.get("identity") if isinstance(record, dict) else None
        if record is not None and not (
            isinstance(record, dict)
            and isinstance(config, dict)
            and isinstance(config.get("plugin", ""), str)
            and (_is_identity(identity) or (identity is None and isinstance(record.get("fingerprint"), str)))
        ):
            raise ValueError("its 'template' entry is not {config, identity}")
        if not isinstance(doc, dict):
            raise ValueError("it is not a JSON object")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserError(
            f"The capture file {path} is damaged ({exc}), so the template the capture was made with is unknown: "
            "write the capture again with `vggtface synth`."
        ) from None
    return record


def _is_identity(value) -> bool:
    return (
        isinstance(value, dict)
        and isinstance(value.get("plugin"), str)
        and isinstance(value.get("version"), str)
        and isinstance(value.get("settings"), dict)
        and isinstance(value.get("resources"), dict)
    )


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


def _describe(identity: dict) -> str:
    """'plugin' (its changed params), as the template check names a template."""
    shown = identity["settings"]
    return f"'{identity['plugin']}'" + (
        f" ({', '.join(f'{k}={v}' for k, v in sorted(shown.items()))})" if shown else ""
    )


class _Oracle(Plugin):
    Params = OracleParams
    location_params = ("capture",)  # synthetic.npz enters the fingerprint by content (resources)
    version = "1"
    licence = "MIT (synthetic data)"

    def consistency(self, params: OracleParams, others) -> str | None:
        """The capture must have been made with the template this run uses (its ground truth
        and UV maps are that template's vertices): the template's identity (plugin, version,
        changed params, files' checksums: :meth:`Plugin.identity`) against the one ``vggtface
        synth`` recorded. Older captures (none recorded, or no identity) pass."""
        folder = _planned_folder(params, others)
        if not folder or "template" not in others:
            return None
        record = recorded_template(str(folder))
        if record is None or record.get("identity") is None:
            return None
        made = record["identity"]
        plugin, tparams = others["template"]
        used = {"plugin": plugin.name, "settings": plugin.changed_params(tparams)}
        if (made["plugin"], made["settings"]) != (used["plugin"], used["settings"]):
            setting = "".join(f" --set template.{k}={v}" for k, v in made["settings"].items())
            return (
                f"The synthetic capture {folder} was made with the template {_describe(made)} "
                f"but this run uses the template {_describe(used)}, so the oracle's ground truth would not match it: "
                f"run with --set template={made['plugin']}{setting}, or make the capture again with this template."
            )
        try:
            current = plugin.identity(tparams)
        except UserError:  # its files are missing: the template stage reports that itself
            return None
        if (current["version"], current["resources"]) == (made["version"], made["resources"]):
            return None
        return (
            f"The synthetic capture {folder} was made with the template {_describe(made)} as this run, but its "
            f"files had other contents or the plugin another version (made with version {made['version']}, "
            f"{made['resources'] or 'no files'}; this run: version {current['version']}, "
            f"{current['resources'] or 'no files'}), "
            "so the oracle's ground truth would not match it: make the capture again with `vggtface synth`, "
            "or use the template files it was made with."
        )

    def suggested_config(self, params: OracleParams, others) -> dict[str, dict]:
        """The template the capture was made with (its recorded configuration), for a run that
        chooses none: a synthetic capture runs on its own template, offline."""
        folder = _planned_folder(params, others)
        if not folder or "://" in str(folder):
            return {}
        record = recorded_template(str(folder))
        return {"template": dict(record["config"])} if record else {}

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
    Params = OracleGeometryParams

    def run(self, inputs: Inputs, params: OracleGeometryParams) -> Result:
        folder, capture = _load(inputs, params)
        arrays, info = geometry_observation(
            capture, params.level, params.seed, return_info=True, scene_warp=params.scene_warp
        )
        attrs = {
            "capture": str(folder),
            "level": params.level,
            "seed": params.seed,
            "metres_per_unit": info["metres_per_unit"],
            "noise": {k: v for k, v in info.items() if k not in ("level", "seed", "metres_per_unit")},
        }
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
