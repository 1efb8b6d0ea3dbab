"""The ``vggtface`` command line (typer).

Heavy modules (torch, pycolmap, model code, zarr) and the modules of one command only
(batch, export, report, evaluation) are imported inside the commands, so ``vggtface
--help``, ``vggtface plugins`` and a cached ``run`` answer quickly. A user mistake raises
:class:`vggtface.plugin.UserError`; :func:`main` prints its one sentence and exits with 2.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import List, Optional

import typer

from vggtface import api, downloads, registry, signals
from vggtface.artifacts import Workspace
from vggtface.config import defaults, merge, parse_overrides, to_toml
from vggtface.demo import check_request, make_synthetic_capture, run_demo
from vggtface.errors import UserError, environment_fault
from vggtface.pipeline import CONFIG_FILE, saved_config, stage_table
from vggtface.progress import enabled
from vggtface.stages import DEFAULT_PLUGINS, ORDER
from vggtface.user_cache import user_cache_dir

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Photos or a phone video of a face -> a mesh with the FLAME face topology (VGGTFace).",
)
stage_app = typer.Typer(invoke_without_command=True, help="Run or list single stages of a workspace.")
app.add_typer(stage_app, name="stage")
models_app = typer.Typer(
    no_args_is_help=False,
    help="The model files the default plugins need (where, size, licence, state); `models download` fetches them.",
)
app.add_typer(models_app, name="models")


@stage_app.callback()
def _stage_needs_a_command(ctx: typer.Context) -> None:
    if ctx.invoked_subcommand is None:  # (no_args_is_help would print the whole help, then fail)
        raise UserError("`vggtface stage` needs a command, run or list; see `vggtface stage --help`.")


SET_HELP = "Override: stage=plugin or stage.param=value (repeatable)."
OFFLINE_HELP = "Never download model files: a missing one stops the run with how to get it (also VGGTFACE_OFFLINE=1)."


def _go_offline(offline: bool) -> None:
    """--offline: no download in this process or the workers it starts (VGGTFACE_OFFLINE, and
    HF_HUB_OFFLINE so that huggingface_hub does not ask the hub either)."""
    if offline:
        import os

        os.environ["VGGTFACE_OFFLINE"] = "1"
        os.environ["HF_HUB_OFFLINE"] = "1"


def _echo(text: str = "") -> None:
    typer.echo(text)


_PROGRESS: dict = {"workspace": None, "done": [], "running": None}
"""What the current command has done, for the one line printed on Ctrl-C."""


def _printer(verbose: bool = True, workspace: str | None = None):
    _PROGRESS.update(workspace=workspace, done=[], running=None)

    def on_event(stage: str, outcome, message: str) -> None:
        if outcome is None and message.startswith("warning:"):
            typer.echo(f"Warning: {message[len('warning:'):].strip()}", err=True)
            return
        if outcome is None and message.startswith("info:"):  # e.g. what is downloaded before the first stage
            typer.echo(message[len("info:"):].strip(), err=True)
            return
        if outcome is None:
            _PROGRESS["running"] = stage
        else:
            _PROGRESS["running"] = None
            if stage not in _PROGRESS["done"]:
                _PROGRESS["done"].append(stage)
        if not verbose:
            return
        if outcome is None:
            if enabled():
                typer.echo(f"  {stage:<9} running ...", err=True)
            return
        secs = f"{outcome.seconds:8.2f} s" if outcome.status == "ran" else "  cached  "
        _echo(f"  {stage:<9} {outcome.plugin:<16} {secs}  {outcome.fingerprint}")

    return on_event


def _report_outputs(outcomes) -> None:
    """The outputs of the last stage this command ran or verified (never another run's mesh)."""
    if not outcomes:
        return
    last = outcomes[-1]
    art = last.artifact
    names = [n for n in art.files() if n.startswith("mesh.")] if last.stage == "mesh" else []
    for name in names:
        _echo(f"  output: {art.file_path(name)}")
    if not names:
        _echo(f"  output: {art.workspace.display(art.path)}")


def _check_stages(names: List[str], option: str) -> None:
    bad = [n for n in names if n not in ORDER]
    if bad:
        raise UserError(f"{option} {', '.join(bad)}: unknown stage; stages are: {', '.join(ORDER)}.")


@app.command()
def run(
    input: str = typer.Argument(..., help="Folder of photos, or a video file."),
    workspace: str = typer.Option(..., "-w", "--workspace", help="Workspace directory or fsspec URL."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML configuration file."),
    set_: List[str] = typer.Option([], "--set", "-s", help=SET_HELP),
    until: Optional[str] = typer.Option(None, help="Stop after this stage."),
    force: List[str] = typer.Option([], help="Re-run this stage and the stages after it, even if cached (repeatable)."),
    fresh: bool = typer.Option(
        False, "--fresh", help="Start from the built-in defaults, not the workspace's config.json."
    ),
    offline: bool = typer.Option(False, "--offline", help=OFFLINE_HELP),
) -> None:
    """Run the whole pipeline on INPUT; cached stages are reused; missing model files are fetched first (not --offline).

    On an existing workspace the configuration comes from its config.json, then --config, then --set.

    --fresh starts from the defaults instead. config.json is what the last successful run and `stage run`s used."""
    _go_offline(offline)
    _check_stages(force, "--force")
    if until is not None:
        _stage_index(until)
    outcomes = api.run(
        input,
        workspace,
        config=config,
        sets=set_,
        until=until,
        force=force,
        fresh=fresh,
        on_event=_printer(workspace=workspace),
    )  # the Python API: the same fingerprints
    _report_outputs(outcomes)


def _existing_workspace(workspace: str) -> Workspace:
    """The workspace a command reads; one sentence where WORKSPACE does not exist, or is a folder
    that holds things but nothing of a workspace (no config.json, no stage folder): a photo folder
    given in place of ``-w``, say. An empty folder is a workspace nothing has run in yet."""
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    try:
        names = {str(e).rstrip("/").rsplit("/", 1)[-1] for e in ws.fs.ls(ws.root, detail=False)}
    except (OSError, NotADirectoryError) as exc:
        raise UserError(f"Workspace {workspace} cannot be listed ({exc}); give the folder a run wrote to.") from None
    if names and not names & {CONFIG_FILE, *ORDER}:
        if "batch.csv" in names:
            raise UserError(
                f"{workspace} is the root of a batch (it holds batch.csv); give one capture's workspace, "
                f"{workspace.rstrip('/')}/NAME, or see them all with `vggtface batch --status {workspace}`."
            )
        raise UserError(
            f"{workspace} is not a vggtface workspace (it has no {CONFIG_FILE} and no stage folder such as frames/ "
            f"or solve/); give the folder that `vggtface run INPUT -w FOLDER` wrote to."
        )
    return ws


def _stage_index(stage: str) -> int:
    if stage not in ORDER:
        raise UserError(f"Unknown stage '{stage}'; stages are: {', '.join(ORDER)}.")
    return ORDER.index(stage)


@stage_app.command("run")
def stage_run(
    stage: str = typer.Argument(..., help="Stage name."),
    workspace: str = typer.Option(..., "-w", "--workspace", help="Workspace directory or fsspec URL."),
    plugin: Optional[str] = typer.Option(None, "--plugin", "-p", help="Plugin to use for this stage."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML configuration file."),
    set_: List[str] = typer.Option([], "--set", "-s", help=SET_HELP + " Bare param=value applies to STAGE."),
    force: bool = typer.Option(False, "--force", help="Re-run even if cached."),
    offline: bool = typer.Option(False, "--offline", help=OFFLINE_HELP),
) -> None:
    """Run one STAGE on the workspace's current upstream artifacts."""
    _go_offline(offline)
    _stage_index(stage)
    ws = _existing_workspace(workspace)
    api.run_stage(
        stage, ws, sets=set_, plugin=plugin, config=config, force=force, on_event=_printer(workspace=workspace)
    )


@stage_app.command("list")
def stage_list(
    workspace: str = typer.Option(..., "-w", "--workspace", help="Workspace directory or fsspec URL."),
) -> None:
    """Status, plugin, fingerprint and seconds of every stage."""
    ws = _existing_workspace(workspace)
    _echo(f"{'stage':<10}{'status':<10}{'plugin':<18}{'fingerprint':<18}{'seconds':>9}{'runs':>6}")
    rows = stage_table(ws)
    for row in rows:
        secs = "" if row["seconds"] is None else f"{row['seconds']:.2f}"
        note = f"  ({row['stale']})" if row["stale"] else ""
        _echo(
            f"{row['stage']:<10}{row['status']:<10}{row['plugin']:<18}{row['fingerprint']:<18}{secs:>9}{row['runs']:>6}{note}"
        )
    stale = [row["stage"] for row in rows if row["status"] == "stale"]
    if stale:
        _echo(
            f"stale (built from inputs that changed since): {', '.join(stale)}; `vggtface stage run {stale[-1]} -w "
            f"{workspace}` rebuilds them."
        )


@app.command("config")
def config_(workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL.")) -> None:
    """The workspace's effective configuration (every stage's plugin and params) as TOML for --config."""
    ws = _existing_workspace(workspace)
    effective = api.config(ws)
    source = "its config.json" if saved_config(ws) else "the defaults (no config.json yet)"
    _echo(f"# effective configuration of {workspace}, from {source}")
    _echo(to_toml(effective))


@app.command()
def verify(workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL.")) -> None:
    """Check every stored artifact against the checksums recorded when it was committed."""
    ws = _existing_workspace(workspace)
    checked, damaged, unmarked = 0, [], []
    for stage in ORDER:
        for fp in ws.runs(stage):
            art = ws.open(stage, fp)
            problems = art.verify()
            checked += 1
            unchecked = "" if art.attrs.get("integrity") else "  (no checksums: stored by an older version)"
            _echo(f"  {stage:<9} {fp}  {'damaged: ' + '; '.join(problems) if problems else 'ok'}{unchecked}")
            if problems:
                damaged.append(f"{stage}/{fp}")
                try:  # so the next run recomputes it rather than serving it as cached
                    art.mark_damaged(problems)
                except OSError:
                    unmarked.append(stage)
    for stage in ORDER:  # stores without their metadata (zarr.json lost or cut short) and current.json naming none
        broken = ws.incomplete(stage)
        rec = ws.current_record(stage)
        named = rec.get("fingerprint") if rec else None
        if named and named not in broken and not ws.is_complete(stage, named):
            _echo(f"  {stage:<9} {named}  damaged: current.json names it, but the store is missing")
            damaged.append(f"{stage}/{named}")
        for fp in broken:
            checked += 1
            _echo(f"  {stage:<9} {fp}  damaged: its zarr.json is missing, unreadable or not marked complete")
            damaged.append(f"{stage}/{fp}")
    if unmarked:
        raise UserError(
            f"{len(damaged)} of {checked} stores are damaged ({', '.join(damaged)}) and the workspace is not writable, "
            f"so they could not be marked: make it writable and run verify again, or re-run with "
            f"{' '.join('--force ' + s for s in dict.fromkeys(unmarked))}."
        )
    if damaged:
        raise UserError(
            f"{len(damaged)} of {checked} stores are damaged ({', '.join(damaged)}); they are marked so, "
            f"and the next run that uses them recomputes them."
        )
    _echo(f"{checked} stores ok")


def _type_name(annotation) -> str:
    """A param's type for `vggtface plugins`: a Literal lists its allowed values (``one of a|b``)."""
    import typing

    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return "one of " + "|".join(str(v) for v in typing.get_args(annotation))
    if origin is typing.Annotated:
        return _type_name(typing.get_args(annotation)[0])
    if origin is not None and any(typing.get_origin(a) is typing.Literal for a in typing.get_args(annotation)):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    return getattr(annotation, "__name__", str(annotation)).replace("typing.", "")


@app.command()
def plugins(stage: Optional[str] = typer.Argument(None, help="Only this stage.")) -> None:
    """Installed plugins, their params and licences, and why one cannot run."""
    stages = ORDER if stage is None else [ORDER[_stage_index(stage)]]
    for name in stages:
        _echo(f"[{name}]")
        for info in registry.describe(name):
            if info.cls is None:
                why = (
                    info.error
                    if info.error.endswith(".")
                    else (f"{info.error} ({info.target}); reinstall the package that provides it")
                )
                _echo(f"  {info.name:<18} BROKEN  {why}")
                continue
            cls = info.cls
            plugin = cls()
            why, note = _weights_status(plugin, cls.Params())
            try:
                why = why or plugin.availability(cls.Params())
            except Exception as exc:  # availability must never break the listing
                why = f"{type(exc).__name__}: {exc}"
            try:
                note = None if why else note or plugin.notice(cls.Params())
            except Exception:  # like availability: never break the listing
                note = None
            status = note or "ok" if not why else "unavailable: " + why.replace("\n", "\n              ")
            mark = f"{info.name} (default)" if DEFAULT_PLUGINS.get(name) == info.name else info.name
            _echo(f"  {mark:<18} v{cls.version:<6} {cls.summary}")
            if cls.licence:
                _echo(f"      licence: {cls.licence}")
            _echo(f"      status: {status}")
            for field, spec in cls.Params.model_fields.items():
                default = spec.get_default(call_default_factory=True)
                ann = _type_name(spec.annotation)
                _echo(f"      {field} ({ann}) = {default!r}  {spec.description or ''}")


def _weights_status(plugin, params) -> tuple[str | None, str | None]:
    """(why it cannot run, what it will download) from the plugin's declared model files, as a
    run would decide: a missing required file that cannot be downloaded now, or the download notice."""
    try:
        files = [wf for wf in plugin.weights(params) if not wf.unused]
    except Exception:  # like availability: never break the listing
        return None, None
    missing = [wf for wf in files if not downloads.check(wf).usable]
    reasons = {wf.name: downloads.blocked_reason(wf) for wf in missing}
    for wf in missing:
        if reasons[wf.name] and not wf.optional:
            return downloads.refusal(wf, reasons[wf.name]), None
    fetchable = [wf for wf in missing if not reasons[wf.name]]
    return None, downloads.notice(fetchable) if fetchable else None


MODEL_SETS_HELP = "Another plugin or params, as for `run` (geometry.hub_repo=facebook/VGGT-1B-Commercial); repeatable."
VERIFY_HELP = "Hash every present file and compare it with its pinned, recorded or hub sha256."


def _declared_weights(sets: List[str]):
    """(stage, plugin name, WeightFile) for every file the default plugins (with ``sets``) declare."""
    cfg = merge(defaults(), parse_overrides(list(sets)))
    out = []
    for name in ORDER:
        entry = dict(cfg[name])
        plugin = registry.load(name, entry.pop("plugin"))
        entry.pop("input", None)  # frames: where the photos are does not change what it needs
        params = registry.make_params(name, plugin, entry)
        out += [(name, plugin.name, wf) for wf in plugin.weights(params)]
    return out


def _state_text(state) -> str:
    wf, sha = state.file, (state.actual_sha256 or state.expected_sha256)[:16]
    if state.status == "partial":
        done = downloads.about(state.size).removeprefix("about ")
        return f"partial ({done} so far; `vggtface models download {wf.group}` resumes it)"
    if state.status == "recorded":
        return f"present, sha256 {sha}... recorded at download (size and time unchanged; --verify hashes it)"
    if state.status == "present" and wf.source == "hub":
        return f"present (the hub's sha256 {sha or '?'}...; --verify compares the file with it)"
    if state.status == "present":
        return "present (sha256 not recorded yet: recorded at first use, or now with --verify)"
    if state.status == "checksum ok":
        return f"checksum ok (sha256 {sha}...)"
    if state.status == "checksum mismatch":
        return f"CHECKSUM MISMATCH (expected {state.expected_sha256[:16]}..., is {state.actual_sha256[:16]}...)"
    if state.status == "too small":
        return f"TOO SMALL ({state.size} bytes: truncated or another file)"
    return state.status


def _models_list(sets: List[str], verify: bool) -> None:

    rows = _declared_weights(sets)
    offline = downloads.offline_reason(rows[0][2]) if rows else None
    _echo(f"Model files of the default plugins (user cache {user_cache_dir()}{'; ' + offline if offline else ''}):")
    missing = []
    for stage, plugin, wf in rows:
        state = downloads.check(wf, verify=verify)
        _echo(f"[{wf.group}] {wf.purpose} ({stage}={plugin}{', optional' if wf.optional else ''})")
        _echo(f"  file:    {wf.filename}, {downloads.about(wf.size)}")
        _echo(f"  state:   {_state_text(state)}")
        _echo(f"  path:    {state.path}")
        _echo(f"  source:  {downloads.describe_source(wf)}")
        _echo(f"  licence: {wf.licence}")
        if wf.unused:
            _echo(f"  note:    not used now: {wf.unused}")
        if not state.usable and not wf.unused:
            missing.append(wf)
    if not rows:
        _echo("  none: the chosen plugins need no model files")
    elif missing:
        groups = sorted({wf.group for wf in missing})
        total = downloads.about(sum(wf.size or 0 for wf in missing))
        which = groups[0] if len(groups) == 1 else "all"
        _echo(
            f"{len(missing)} file(s) to fetch ({total}): `vggtface models download {which}` "
            "(`vggtface run` also fetches them before its first stage, unless --offline)."
        )
    else:
        _echo("Every file a run would read is present.")


@models_app.callback(invoke_without_command=True)
def models(
    ctx: typer.Context,
    set_: List[str] = typer.Option([], "--set", "-s", help=MODEL_SETS_HELP),
    verify: bool = typer.Option(False, "--verify", help=VERIFY_HELP),
) -> None:
    """The model files each default plugin needs: where they are kept, size, licence, state (as `models list`)."""
    if ctx.invoked_subcommand is None:
        _models_list(set_, verify)


@models_app.command("list")
def models_list(
    set_: List[str] = typer.Option([], "--set", "-s", help=MODEL_SETS_HELP),
    verify: bool = typer.Option(False, "--verify", help=VERIFY_HELP),
) -> None:
    """The model files each default plugin needs: where they are cached, size, licence and state."""
    _models_list(set_, verify)


@models_app.command("download")
def models_download(
    names: List[str] = typer.Argument(None, help="vggt, pixel3dmm, facer or all (default: all)."),
    set_: List[str] = typer.Option([], "--set", "-s", help=MODEL_SETS_HELP),
) -> None:
    """Fetch model files into their caches (progress bar on a terminal); a partial download is resumed,
    a file failing its checksum is fetched again."""
    rows = _declared_weights(set_)
    groups = sorted({wf.group for _, _, wf in rows})
    wanted = list(names or ["all"])
    bad = [n for n in wanted if n != "all" and n not in groups]
    if bad:
        raise UserError(f"Unknown model group '{bad[0]}'; choose from {', '.join(groups + ['all'])}.")
    chosen, skipped = [], []
    for _, _, wf in rows:
        if "all" not in wanted and wf.group not in wanted:
            continue
        if wf.unused and wf.group not in wanted:
            skipped.append(wf)
        elif wf.name not in {c.name for c in chosen}:
            chosen.append(wf)
    for wf in skipped:
        _echo(f"skipped {wf.filename}: {wf.unused}; `vggtface models download {wf.group}` fetches it anyway")
    failures = []
    for wf in chosen:
        try:
            path = downloads.download(wf, echo=lambda line: typer.echo(line, err=True), replace=True)
        except UserError as exc:
            failures.append(str(exc))
            continue
        state = downloads.check(wf)
        sha = (state.actual_sha256 or state.expected_sha256)[:16]
        _echo(f"  {wf.filename}: {path}{f'  sha256 {sha}...' if sha else ''}")
    if len(failures) == 1:
        raise UserError(failures[0])
    if failures:
        raise UserError(f"{len(failures)} of {len(chosen)} downloads failed:\n" + "\n".join("  " + f for f in failures))


@app.command()
def inspect(
    workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL."),
    stage: Optional[str] = typer.Argument(None, help="Only this stage."),
    export: Optional[Path] = typer.Option(
        None, "--export", help="Write PNG views, overlays, renders and PLY point clouds here."
    ),
    gt: Optional[Path] = typer.Option(
        None,
        "--gt",
        help="Ground-truth mesh with the template's vertices (e.g. a synth capture's ground_truth.ply): adds "
            "solve/error_mm.png.",
    ),
    gt_unit: str = typer.Option("m", "--gt-unit", help="Unit of the --gt mesh's coordinates: m, cm or mm."),
) -> None:
    """Summaries of the artifacts (arrays, ranges, attrs, timings); --export writes PNG/PLY views."""
    ws = _existing_workspace(workspace)
    if stage is not None:
        _stage_index(stage)
    gt_vertices = _gt_vertices(gt, gt_unit)
    from vggtface.inspection import summarize

    _echo(summarize(ws, stage))
    if export is not None:
        from vggtface.export import export as export_views

        paths = export_views(ws, export, None if stage is None else [stage], gt=gt_vertices)
        _echo(f"wrote {len(paths)} files to {export}")


def _gt_vertices(gt: Optional[Path], gt_unit: str = "m"):
    """The vertices of a --gt mesh in metres (or None), read in ``gt_unit``; a missing or unreadable
    file or an unknown unit is a user error, a size no face has is a warning (as in ``eval``)."""
    if gt is None:
        return None
    from vggtface.evaluation import GT_UNITS, load_mesh, unit_warning

    if gt_unit not in GT_UNITS:
        raise UserError(f"--gt-unit {gt_unit}: give one of {', '.join(GT_UNITS)}.")
    if not gt.is_file():
        raise UserError(f"--gt file {gt} does not exist.")
    vertices = load_mesh(gt)["vertices"]
    warning = unit_warning(vertices, GT_UNITS[gt_unit])
    if warning:
        typer.echo(f"Warning: {warning}.", err=True)
    return vertices * GT_UNITS[gt_unit]


@app.command()
def report(
    workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL."),
    out: Optional[Path] = typer.Option(
        None, "-o", "--out", help="HTML file to write (default: WS/report.html for a local workspace)."
    ),
    gt: Optional[Path] = typer.Option(
        None, "--gt", help="Ground-truth mesh with the template's vertices: adds the error in mm."
    ),
    gt_unit: str = typer.Option("m", "--gt-unit", help="Unit of the --gt mesh's coordinates: m, cm or mm."),
) -> None:
    """One self-contained HTML page: configuration, stages, warnings, convergence, overlays, renders, texture."""
    ws = _existing_workspace(workspace)
    if out is None:
        if "://" in str(workspace) and not str(workspace).startswith("file://"):
            raise UserError(f"Workspace {workspace} is not a local folder; pass -o FILE for the report.")
        out = Path(str(workspace).removeprefix("file://")) / "report.html"
    from vggtface.report import write_report

    info = write_report(ws, out, _gt_vertices(gt, gt_unit))
    _echo(f"wrote {info['path']} ({info['bytes'] / 1e6:.2f} MB, {info['images']} images, {info['seconds']:.2f} s)")


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Output folder for the synthetic capture."),
    views: int = typer.Option(16, help="Number of views."),
    seed: int = typer.Option(0, help="Random seed."),
    size: int = typer.Option(518, help="Image size in pixels."),
    template: str = typer.Option("procedural", help="Template plugin (procedural, flame-face)."),
    set_: List[str] = typer.Option([], "--set", "-s", help="Template params: template.param=value."),
) -> None:
    """Write a synthetic capture (views + ground truth); run it with --set geometry=oracle --set uv=oracle
    (their `level` param chooses the noise: none, low, typical, hard, stress)."""
    check_request(out, views, size)
    make_synthetic_capture(out, template=template, template_sets=set_, views=views, seed=seed, size=size)
    _echo(f"wrote synthetic capture to {out}")


@app.command()
def demo(
    out: Path = typer.Argument(Path("vggtface-demo"), help="Output folder (capture + workspace)."),
    level: str = typer.Option("typical", help="Noise level of the oracle backbone and UV plugins."),
    views: int = typer.Option(16, help="Number of views."),
    template: Optional[str] = typer.Option(None, help="Template plugin (default: procedural, no files needed)."),
    set_: List[str] = typer.Option([], "--set", "-s", help=SET_HELP),
    seed: int = typer.Option(0, help="Random seed."),
) -> None:
    """Offline end-to-end run on a synthetic capture; prints stage times and errors in mm."""
    run_demo(
        out,
        level=level,
        views=views,
        template=template or "procedural",
        sets=set_,
        seed=seed,
        echo=_echo,
        on_event=_printer(),
    )


MESH_FILE = "<ws>/mesh/<run>.zarr/files/mesh.ply"


@app.command("eval")
def eval_(
    mesh: Path = typer.Argument(..., help="Mesh to evaluate (PLY/OBJ)."),
    gt: Path = typer.Option(..., "--gt", help="Ground-truth mesh (PLY/OBJ), in the unit --gt-unit names."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the metrics as JSON."),
    samples: int = typer.Option(20000, "--samples", min=100, help="Area-uniform chamfer samples per surface."),
    gt_unit: str = typer.Option("m", "--gt-unit", help="Unit of the --gt mesh's coordinates: m, cm or mm."),
) -> None:
    """Similarity-align MESH to GT; per-vertex error and chamfer in mm (per-vertex pairs only when
    both share the template; otherwise ICP)."""
    import json

    from vggtface.evaluation import GT_UNITS, evaluate, load_mesh, unit_warning

    if gt_unit not in GT_UNITS:
        raise UserError(f"--gt-unit {gt_unit}: give one of {', '.join(GT_UNITS)}.")
    for p, what in ((mesh, "MESH"), (gt, "--gt")):
        if p.is_dir():
            raise UserError(f"{what} {p} is a folder; give a mesh file (.ply, .obj, .glb or .npz), e.g. {MESH_FILE}.")
        if not p.is_file():
            raise UserError(f"{what} file {p} does not exist.")
    if json_out is not None and (json_out.is_dir() or not json_out.parent.is_dir()):
        why = "that is a folder" if json_out.is_dir() else f"{json_out.parent} is no existing folder"
        raise UserError(f"--json {json_out}: {why}; give a file path in an existing folder.")
    warning = unit_warning(load_mesh(gt)["vertices"], GT_UNITS[gt_unit])
    if warning:
        typer.echo(f"Warning: {warning}.", err=True)
    metrics = evaluate(mesh, gt, samples=samples, gt_unit_m=GT_UNITS[gt_unit])
    for key, value in metrics.items():
        _echo(f"{key:<28} {value:.4f}" if isinstance(value, float) else f"{key:<28} {value}")
    if json_out is not None:
        json_out.write_text(json.dumps(metrics, indent=1))


@models_app.command("convert")
def models_convert(
    src: Path = typer.Argument(..., help="Pixel3DMM Lightning checkpoint (uv.ckpt)."),
    out: Path = typer.Argument(..., help="safetensors file to write (weights + config as JSON metadata)."),
    plugin: str = typer.Option("pixel3dmm", "--plugin", "-p", help="uv plugin whose checkpoint format SRC is in."),
    trust_checkpoint: bool = typer.Option(
        False,
        "--trust-checkpoint",
        help="Read SRC with full unpickling (may run code from the file); default: an allow-list.",
    ),
) -> None:
    """Convert a UV network checkpoint to safetensors, so that only a file that cannot run code is kept."""
    uv = registry.load("uv", plugin)
    convert = getattr(type(uv), "convert_checkpoint", None)
    if convert is None:
        raise UserError(f"The uv plugin '{plugin}' has no checkpoint conversion: use --plugin pixel3dmm.")
    summary = convert(str(src), str(out), trust=trust_checkpoint)
    _echo(f"wrote {out}: {summary['tensors']} tensors, {summary['values']:,} values, {summary['bytes'] / 2**20:.1f} MB")
    if "backbone" in summary:
        _echo(
            f"checked: it loads as uv={plugin} (backbone {summary['backbone']}; "
            f"{len(summary['skipped'])} tensor(s) not on the UV path kept but unused)"
        )
    _echo(f"use it with --set uv.checkpoint={out}")


def _bench_summary(ep) -> str:
    """The first line of a benchmark module's docstring, without its ```vggtface bench NAME``:` prefix."""
    main = ep.load()
    line = ((sys.modules[main.__module__].__doc__ or "").strip().splitlines() or [ep.name])[0]
    return line.split(": ", 1)[1] if line.startswith("`") and ": " in line else line


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []})
def bench(
    ctx: typer.Context, name: str = typer.Argument(..., help="Benchmark: `vggtface bench help` lists them.")
) -> None:
    """Benchmark tables (solvers on synthetic captures, VGGT, the pipeline, batch, ...). Extra args go to it."""
    from importlib.metadata import entry_points

    eps = {ep.name: ep for ep in entry_points(group="vggtface.bench")}
    if name in ("--help", "-h", "help"):
        _echo("Usage: vggtface bench NAME [ARGS]...\n")
        _echo("Benchmark tables; `vggtface bench NAME --help` lists the arguments of one.\n")
        for ep_name in sorted(eps):
            _echo(f"  {ep_name:<15} {_bench_summary(eps[ep_name])}")
        return
    if name not in eps:
        raise UserError(f"Unknown benchmark '{name}'; available: {', '.join(sorted(eps)) or 'none'}.")
    import argparse

    def refuse(parser: argparse.ArgumentParser, message: str):  # argparse's usage error, as the CLI's sentence
        raise UserError(f"{message[:1].upper()}{message[1:]}; see `{parser.prog} --help`.")

    error = argparse.ArgumentParser.error
    argparse.ArgumentParser.error = refuse
    try:
        code = eps[name].load()(list(ctx.args))
    finally:
        argparse.ArgumentParser.error = error
    raise typer.Exit(int(code or 0))


@app.command()
def batch(
    inputs: Optional[List[str]] = typer.Argument(
        None,
        help="Capture folders or videos, or one manifest (.csv with input,name,set columns, or text: INPUT [NAME] "
            "[--set ...] per line).",
    ),
    workspace: Optional[str] = typer.Option(
        None, "-w", "--workspace", help="ROOT folder or fsspec URL (s3://...): capture NAME goes to ROOT/NAME."
    ),
    executor: str = typer.Option(
        "local",
        "--executor",
        "-e",
        help="local (processes on this machine) or ray (Ray actors; needs the optional extra: pip install "
            "'vggtface\\[ray]').",
    ),
    address: Optional[str] = typer.Option(
        None, "--address", help="Ray cluster address (default: a local Ray instance)."
    ),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML configuration file for every capture."),
    set_: List[str] = typer.Option(
        [], "--set", "-s", help=SET_HELP + " Applies to every capture; a manifest's per-capture --set comes after."
    ),
    until: Optional[str] = typer.Option(None, help="Stop after this stage."),
    workers: List[str] = typer.Option(
        [], "--workers", help="Workers per pool, e.g. cpu=3,geometry=1,uv=1 (default: from the resources)."
    ),
    model_gpus: Optional[float] = typer.Option(
        None, "--model-gpus", help="GPUs declared per model worker (Ray; default: a share of one GPU, 0 without GPUs)."
    ),
    retries: int = typer.Option(2, help="Times a capture whose worker died is run again."),
    strict: bool = typer.Option(False, "--strict", help="Exit 1 when any capture failed (default: report and exit 0)."),
    status: Optional[str] = typer.Option(
        None, "--status", metavar="ROOT", help="Print ROOT/batch.csv of an earlier batch and exit."
    ),
    offline: bool = typer.Option(False, "--offline", help=OFFLINE_HELP),
) -> None:
    """Many captures, one workspace each (ROOT/NAME); model stages in long-lived workers; summary in ROOT/batch.csv."""
    _go_offline(offline)
    from vggtface.batch.command import batch_command

    code = batch_command(
        list(inputs or []),
        workspace,
        executor=executor,
        address=address,
        config=None if config is None else str(config),
        sets=set_,
        until=until,
        workers=workers,
        model_gpus=model_gpus,
        retries=retries,
        strict=strict,
        status=status,
        echo=_echo,
        err=lambda text: typer.echo(text, err=True),
    )
    raise typer.Exit(code)


ISSUES_PLACEHOLDER = "<the project's issue tracker>"


def main(argv: list[str] | None = None) -> int:
    """Console entry point, the one error path of every command.

    Exit status 0: done (``vggtface`` alone and ``--help`` print the help). 2: a usage error, a
    user error or a fault of the environment (disk full, permission denied, read-only file
    system, a name too long, out of memory), told in one sentence on stderr. 130 / 143: Ctrl-C /
    SIGTERM, one line. 1: a bug of vggtface: its traceback and a line asking to report it.
    """
    previous = signals.install()
    try:
        code = app(args=argv, prog_name="vggtface", standalone_mode=False)
        return code if isinstance(code, int) else 0
    except signals.Interrupted as sig:
        typer.echo(_interrupt_line(sig.name), err=True)
        return sig.exit_code
    except KeyboardInterrupt:
        typer.echo(_interrupt_line("Ctrl-C"), err=True)
        return 130
    except UserError as err:
        return _fail(str(err))
    except BrokenPipeError:  # `vggtface plugins | head`: the reader has gone, nothing to tell
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except SystemExit:
        raise
    except BaseException as exc:  # click's and typer's exceptions (either copy), the environment's, ours
        kind = _click_kind(exc)
        if kind == "exit":
            return int(getattr(exc, "exit_code", 0) or 0)
        if kind == "abort":
            typer.echo(_interrupt_line("Ctrl-C"), err=True)
            return 130
        if kind == "help":
            ctx = getattr(exc, "ctx", None)
            if ctx is None or ctx.parent is None:  # `vggtface` alone: the help, as --help
                text = exc.format_message() if hasattr(exc, "format_message") else str(exc)
                if text.strip():  # (typer's rich help has already printed itself)
                    typer.echo(text)
                return 0
            subs = sorted(getattr(ctx.command, "commands", {}) or {})
            return _fail(
                f"`{ctx.command_path}` needs a command ({', '.join(subs) or 'see its help'}); "
                f"see `{ctx.command_path} --help`."
            )
        if kind in ("usage", "click"):
            return _fail(_usage_sentence(exc, argv))
        ws, running = _PROGRESS.get("workspace"), _PROGRESS.get("running")
        given = argv if argv is not None else sys.argv[1:]
        option = next((a for a in given if a in ("-w", "--workspace")), None)  # where the command writes, if given
        fault = environment_fault(exc, f"the {running} store in {ws}" if ws and running else ws, option)
        if fault is not None:
            return _fail(fault)
        import traceback

        traceback.print_exception(exc)
        owner = registry.third_party_owner(exc.__traceback__)
        if owner is not None:
            typer.echo(
                f"This is a bug in the plugin package {owner}, not something you did; please report it to its "
                f"authors with the command you ran and the traceback above.",
                err=True,
            )
        else:
            typer.echo(
                f"This is a bug in vggtface, not something you did; please report it at {_issues_url()} "
                f"with the command you ran and the traceback above.",
                err=True,
            )
        return 1
    finally:
        signals.restore(previous)


def _fail(sentence: str) -> int:
    """Print the error of the command (one sentence on one line; a list of problems found
    before any stage ran keeps its lines); exit status 2."""
    text = sentence.strip()
    typer.echo(f"Error: {text if chr(10) in text else ' '.join(text.split())}", err=True)
    return 2


def _click_kind(exc: BaseException) -> str | None:
    """What a click exception (click's own or the copy typer vendors) is, by its class names:
    "exit", "abort", "help" (no arguments where some are needed), "usage" or "click"."""
    names = {cls.__name__ for cls in type(exc).__mro__}
    module = type(exc).__module__ or ""
    if not (module.startswith(("click", "typer")) or "click" in module):
        return None
    if "NoArgsIsHelpError" in names:
        return "help"
    if "Exit" in names:
        return "exit"
    if "Abort" in names:
        return "abort"
    if "UsageError" in names:
        return "usage"
    if "ClickException" in names:
        return "click"
    return None


def _usage_sentence(exc: BaseException, argv: list[str] | None) -> str:
    """One sentence for a usage error: click's message, a hint, and the --help to read."""
    message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    message = " ".join(str(message).split()).rstrip(".")
    message = re.sub(r"\. Did you mean (.+?)\?$", r" (did you mean \1?)", message)  # click's hint, in the sentence
    ctx = getattr(exc, "ctx", None)
    args = list(sys.argv[1:] if argv is None else argv)
    path = getattr(ctx, "command_path", None) or _command_path(args)
    hint = ""
    option = getattr(exc, "option_name", None)
    if type(exc).__name__ == "NoSuchOption" and option and not option.startswith("--"):
        dashed = next((a for a in args if a.startswith(option) and len(a) > 2 and not a.startswith("--")), None)
        if dashed is not None:
            hint = f" (to give the path {dashed}, write it as ./{dashed} or after `--`)"
    return f"{message}{hint}; see `{path} --help`."


def _command_path(args: list[str]) -> str:
    """``vggtface`` and the (sub)command named at the start of ``args`` (an error raised before
    click made a context for it)."""
    words = ["vggtface"]
    commands = _commands(app)
    if args and args[0] in commands:
        words.append(args[0])
        group = commands[args[0]]
        if group is not None and len(args) > 1 and args[1] in _commands(group):
            words.append(args[1])
    return " ".join(words)


def _commands(typer_app: typer.Typer) -> dict[str, typer.Typer | None]:
    """Command name -> its sub-app (a group such as ``stage``) or None."""
    out: dict[str, typer.Typer | None] = {
        c.name or c.callback.__name__.replace("_", "-"): None for c in typer_app.registered_commands
    }
    out.update({g.name: g.typer_instance for g in typer_app.registered_groups if g.name})
    return out


def _issues_url() -> str:
    """The issue tracker from the installed package's metadata (a ``Project-URL`` named like
    issues, bugs or tracker), else a placeholder."""
    try:
        from importlib.metadata import metadata

        for entry in metadata("vggtface").get_all("Project-URL") or []:
            label, _, url = entry.partition(",")
            if any(w in label.lower() for w in ("issue", "bug", "tracker")) and url.strip():
                return url.strip()
    except Exception:  # no metadata (a source checkout): the placeholder
        pass
    return ISSUES_PLACEHOLDER


def _interrupt_line(what: str = "Ctrl-C") -> str:
    """One line: what was interrupted, by what, and what was kept."""
    done, running, ws = _PROGRESS["done"], _PROGRESS["running"], _PROGRESS["workspace"]
    kept = f"kept the complete stages {', '.join(done)}" if done else "no stage had completed"
    where = f" in {ws}" if ws else ""
    during = f" during stage {running} (its partial store was removed)" if running else ""
    by = "" if what == "Ctrl-C" else f" by {what}"
    return f"Interrupted{by}{during}; {kept}{where}; re-run to resume."


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
