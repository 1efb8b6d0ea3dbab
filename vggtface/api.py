"""The Python API: what the ``vggtface`` command line does, as functions.

The CLI calls these same functions, so a configuration gives the same fingerprints whichever
way it is run: a run made here is a full cache hit for ``vggtface run`` with the same input and
``--set``s, and the other way round::

    from vggtface import api

    outcomes = api.run("photos/", "ws/", sets=["solve=ceres-ba", "tracks.k=8"], until="mesh")
    mesh = api.open_artifact("ws/", "mesh")          # the current mesh store (read-only)
    vertices, faces = mesh["vertices"], mesh["faces"]
    print(mesh.file_path("mesh.ply"), mesh.attrs["frame"])
    api.run_stage("tracks", "ws/", sets=["k=8"])      # one stage on the current upstream artifacts
    api.config("ws/")                                # the effective configuration (stage -> params)

``config`` is a TOML file (as ``--config``) or a mapping ``stage -> {"plugin": ..., param: ...}``
(``stage -> "plugin"`` also works); ``sets`` are ``--set`` strings. Errors the user can fix
raise :class:`vggtface.errors.UserError` (one sentence). An :class:`~vggtface.artifacts.Artifact`
reads arrays by name (``art["depth"]``, ``art.shape("depth")``, ``art.names()``), its
``attrs`` (plugin, params, inputs, fingerprint, seconds ...) and the files beside them
(``art.files()``, ``art.read_file(name)``, ``art.file_path(name)``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping

from vggtface.artifacts import Artifact, Workspace
from vggtface.config import Config, load_toml, merge, parse_overrides
from vggtface.errors import UserError
from vggtface.pipeline import CONFIG_FILE, EventHook, Pipeline, StageOutcome
from vggtface.stages import ORDER
from vggtface.suggestions import with_suggestions

__all__ = ["config", "open_artifact", "run", "run_stage", "UserError"]

def _workspace(workspace: str | Path | Workspace) -> Workspace:
    return workspace if isinstance(workspace, Workspace) else Workspace(str(workspace))


def _layers(config: str | Path | Mapping[str, Any] | None, sets: Iterable[str]) -> Config:
    """``config`` (TOML path or mapping) then ``sets``, as the CLI layers --config and --set."""
    layers: list[Config] = []
    if isinstance(config, (str, Path)):
        layers.append(load_toml(config))
    elif config is not None:
        layers.append({s: ({"plugin": v} if isinstance(v, str) else dict(v)) for s, v in config.items()})
        bad = [s for s in layers[-1] if s not in ORDER]
        if bad:
            raise UserError(f"Unknown stage '{bad[0]}' in the configuration; stages are: {', '.join(ORDER)}.")
    layers.append(parse_overrides(list(sets)))
    return merge({}, *layers)


def input_path(input: str | Path) -> str:
    """The frames stage's ``input``: an fsspec URL as given, a local path made absolute; a
    missing path is a :class:`UserError`."""
    text = str(input)
    if "://" in text:
        return text
    path = Path(text)
    if not path.exists():
        raise UserError(f"Input {text} does not exist; give a folder of photos, a list of photos or a video file.")
    return str(path.resolve())


def _check_stages(names: Iterable[str], option: str) -> None:
    bad = [n for n in names if n not in ORDER]
    if bad:
        raise UserError(f"{option} {', '.join(bad)}: unknown stage; stages are: {', '.join(ORDER)}.")


def run(input: str | Path, workspace: str | Path | Workspace, *, config: str | Path | Mapping[str, Any] | None = None,
        sets: Iterable[str] = (), until: str | None = None, force: Iterable[str] = (), fresh: bool = False,
        on_event: EventHook | None = None) -> list[StageOutcome]:
    """Run the pipeline on ``input`` in ``workspace`` (``vggtface run``); cached stages are reused.

    The configuration starts from the workspace's ``config.json`` (``fresh``: the defaults),
    then ``config``, then ``sets``; a stage none of them chooses takes what the run's plugins
    suggest (:mod:`vggtface.suggestions`: a synthetic capture run with an oracle plugin uses the
    capture's template). ``until``: the last stage to run; ``force``:
    stages to re-run (and what follows them). Returns one outcome per stage run or verified,
    in order (``outcome.artifact`` is the store).
    """
    force = list(force)
    _check_stages(force, "--force")
    if until is not None:
        _check_stages([until], "--until")
    stages = ORDER if until is None else ORDER[: ORDER.index(until) + 1]
    late = [f for f in force if f not in stages]
    if late:
        raise UserError(
            f"--force {', '.join(late)}: {'that stage comes' if len(late) == 1 else 'those stages come'} after "
            f"--until {until}, so this run would not run {'it' if len(late) == 1 else 'them'}; drop the --force or "
            f"give a later --until."
        )
    cfg = merge(_layers(config, sets), {"frames": {"input": input_path(input)}})
    ws = _workspace(workspace)
    cfg = with_suggestions(cfg, None if fresh else (ws.read_json(CONFIG_FILE) if ws.exists() else None))
    pipe = Pipeline(ws, cfg, on_event=on_event) if fresh else Pipeline.from_workspace(ws, cfg, on_event=on_event)
    return pipe.run(list(stages), force=set(force))


def run_stage(stage: str, workspace: str | Path | Workspace, *, sets: Iterable[str] = (), plugin: str | None = None,
              config: str | Path | Mapping[str, Any] | None = None, force: bool = False,
              on_event: EventHook | None = None) -> StageOutcome:
    """Run one ``stage`` on the workspace's current upstream artifacts (``vggtface stage run``).

    A bare ``param=value`` in ``sets`` applies to ``stage``; ``plugin`` chooses its plugin; a
    value for another stage that changes it is refused (:func:`_refuse_other_stages`). Stale
    upstream stages, and deleted ones a stage below was built from, are rebuilt first with the
    workspace's configuration, so results of two configurations never mix.
    """
    _check_stages([stage], "stage")
    ws = _workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {ws.url} does not exist; create it with `vggtface run INPUT -w {ws.url}`.")

    def qualified(item: str) -> str:  # bare param=value applies to STAGE; stage=plugin and stage.param stay
        key = item.split("=", 1)[0].strip()
        return item if "=" not in item or "." in key or key in ORDER else f"{stage}.{item}"

    items = [qualified(s) for s in sets]
    if plugin:
        items = [f"{stage}={plugin}"] + items
    layers = _layers(config, items)
    _refuse_other_stages(stage, ws, config, items, layers)
    pipe = Pipeline.from_workspace(ws, layers, on_event=on_event)
    return pipe.run_stage(stage, force=force)


def _refuse_other_stages(stage: str, ws: Workspace, config: Any, items: list[str], layers: Config) -> None:
    """``stage run STAGE`` runs STAGE only: a --set or --config value that would change another
    stage's plugin or params is refused rather than ignored (it would only take effect if that
    stage happened to be rebuilt as stale). Values equal to the workspace's pass."""
    saved = ws.read_json(CONFIG_FILE)
    saved = saved if isinstance(saved, dict) else {}
    before, after = Pipeline(ws, saved), Pipeline(ws, merge(saved, layers))
    for other in layers:
        if other == stage:
            continue
        try:
            old = before.resolve(other)
            old_key = (old.plugin.name, old.params_json)
        except UserError:  # the saved value itself is bad: validation reports it
            old_key = None
        new = after.resolve(other)
        if old_key == (new.plugin.name, new.params_json):
            continue
        given = [i for i in items if i.split("=", 1)[0].strip().split(".", 1)[0] == other]
        if given:
            source = " ".join(f"--set {i}" for i in given)
        else:
            source = f"--config {config}" if isinstance(config, (str, Path)) else "the configuration given"
        raise UserError(
            f"`vggtface stage run {stage}` runs only the {stage} stage, but {source} changes the {other} stage; "
            f"give it to `vggtface stage run {other} -w {ws.url}` or to `vggtface run INPUT -w {ws.url}` instead."
        )


def open_artifact(workspace: str | Path | Workspace, stage: str, fingerprint: str | None = None) -> Artifact:
    """A stage's store, read-only: the current one, or the run ``fingerprint`` (16 hex digits,
    as ``vggtface stage list`` shows). Arrays are read lazily and checked against their
    checksums."""
    _check_stages([stage], "stage")
    ws = _workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {ws.url} does not exist; create it with `vggtface run INPUT -w {ws.url}`.")
    if fingerprint is None:
        art = ws.current(stage)
        if art is None:
            raise UserError(f"Workspace {ws.url} has no current '{stage}' artifact; run the pipeline (or `vggtface "
                f"stage run {stage}`) first.")
        return art
    if fingerprint not in ws.runs(stage):
        raise UserError(
            f"Workspace {ws.url} has no complete '{stage}' store {fingerprint}; its runs: "
            f"{', '.join(ws.runs(stage)) or 'none'}."
        )
    return ws.open(stage, fingerprint)


def config(workspace: str | Path | Workspace) -> dict[str, dict[str, Any]]:
    """The workspace's effective configuration: stage -> {"plugin": ..., every param} (what
    ``vggtface config`` prints as TOML, and what the next ``run`` starts from)."""
    ws = _workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {ws.url} does not exist; create it with `vggtface run INPUT -w {ws.url}`.")
    pipe = Pipeline.from_workspace(ws)
    effective: dict[str, dict[str, Any]] = {}
    for stage, entry in pipe.config.items():
        try:
            rs = pipe.resolve(stage)
        except UserError:  # a plugin that no longer loads: what was saved
            effective[stage] = dict(entry)
            continue
        effective[stage] = {"plugin": rs.plugin.name, **rs.params_json}
    return effective
