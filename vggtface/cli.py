"""The ``vggtface`` command line (typer).

Heavy modules (torch, pycolmap, model code, zarr) and the modules of one command only
(batch, export, report, evaluation) are imported inside the commands, so ``vggtface
--help``, ``vggtface plugins`` and a cached ``run`` answer quickly. A user mistake raises
:class:`vggtface.plugin.UserError`; :func:`main` prints its one sentence and exits with 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from vggtface import api, registry
from vggtface.artifacts import Workspace
from vggtface.config import to_toml
from vggtface.demo import make_synthetic_capture, run_demo
from vggtface.errors import UserError
from vggtface.pipeline import CONFIG_FILE, stage_table
from vggtface.progress import enabled
from vggtface.stages import DEFAULT_PLUGINS, ORDER

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Photos or a phone video of a face -> a mesh with the FLAME face topology (VGGTFace).",
)
stage_app = typer.Typer(no_args_is_help=True, help="Run or list single stages of a workspace.")
app.add_typer(stage_app, name="stage")

SET_HELP = "Override: stage=plugin or stage.param=value (repeatable)."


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
    fresh: bool = typer.Option(False, "--fresh", help="Start from the built-in defaults, not the workspace's config.json."),
) -> None:
    """Run the whole pipeline on INPUT; cached stages are reused.

    On an existing workspace the configuration starts from its config.json (the last
    successful run and `stage run`s), then --config, then --set; --fresh starts from the defaults."""
    _check_stages(force, "--force")
    if until is not None:
        _stage_index(until)
    outcomes = api.run(input, workspace, config=config, sets=set_, until=until, force=force, fresh=fresh,
                       on_event=_printer(workspace=workspace))  # the Python API: the same fingerprints
    _report_outputs(outcomes)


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
) -> None:
    """Run one STAGE on the workspace's current upstream artifacts."""
    _stage_index(stage)
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    api.run_stage(stage, ws, sets=set_, plugin=plugin, config=config, force=force, on_event=_printer(workspace=workspace))


@stage_app.command("list")
def stage_list(workspace: str = typer.Option(..., "-w", "--workspace", help="Workspace directory or fsspec URL.")) -> None:
    """Status, plugin, fingerprint and seconds of every stage."""
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    _echo(f"{'stage':<10}{'status':<10}{'plugin':<18}{'fingerprint':<18}{'seconds':>9}{'runs':>6}")
    rows = stage_table(ws)
    for row in rows:
        secs = "" if row["seconds"] is None else f"{row['seconds']:.2f}"
        note = f"  ({row['stale']})" if row["stale"] else ""
        _echo(f"{row['stage']:<10}{row['status']:<10}{row['plugin']:<18}{row['fingerprint']:<18}{secs:>9}{row['runs']:>6}{note}")
    stale = [row["stage"] for row in rows if row["status"] == "stale"]
    if stale:
        _echo(f"stale (built from inputs that changed since): {', '.join(stale)}; `vggtface stage run {stale[-1]} -w {workspace}` rebuilds them.")


@app.command("config")
def config_(workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL.")) -> None:
    """The workspace's effective configuration (every stage's plugin and params) as TOML for --config."""
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    effective = api.config(ws)
    source = "its config.json" if ws.read_json(CONFIG_FILE) else "the defaults (no config.json yet)"
    _echo(f"# effective configuration of {workspace}, from {source}")
    _echo(to_toml(effective))


@app.command()
def verify(workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL.")) -> None:
    """Check every stored artifact against the checksums recorded when it was committed."""
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    checked, damaged = 0, []
    for stage in ORDER:
        for fp in ws.runs(stage):
            art = ws.open(stage, fp)
            problems = art.verify()
            checked += 1
            unchecked = "" if art.attrs.get("integrity") else "  (no checksums: stored by an older version)"
            _echo(f"  {stage:<9} {fp}  {'damaged: ' + '; '.join(problems) if problems else 'ok'}{unchecked}")
            if problems:
                damaged.append(f"{stage}/{fp}")
    if damaged:
        raise UserError(f"{len(damaged)} of {checked} stores are damaged ({', '.join(damaged)}); the next run recomputes them.")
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
                _echo(f"  {info.name:<18} BROKEN  {info.error} ({info.target}); reinstall the package that provides it")
                continue
            cls = info.cls
            plugin = cls()
            try:
                why = plugin.availability(cls.Params())
            except Exception as exc:  # availability must never break the listing
                why = f"{type(exc).__name__}: {exc}"
            try:
                note = None if why else plugin.notice(cls.Params())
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


@app.command()
def inspect(
    workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL."),
    stage: Optional[str] = typer.Argument(None, help="Only this stage."),
    export: Optional[Path] = typer.Option(None, "--export", help="Write PNG views, overlays, renders and PLY point clouds here."),
    gt: Optional[Path] = typer.Option(None, "--gt", help="Ground-truth mesh with the template's vertices (e.g. a synth capture's ground_truth.ply): adds solve/error_mm.png."),
) -> None:
    """Summaries of the artifacts (arrays, ranges, attrs, timings); --export writes PNG/PLY views."""
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    if stage is not None:
        _stage_index(stage)
    gt_vertices = _gt_vertices(gt)
    from vggtface.inspection import summarize
    _echo(summarize(ws, stage))
    if export is not None:
        from vggtface.export import export as export_views
        paths = export_views(ws, export, None if stage is None else [stage], gt=gt_vertices)
        _echo(f"wrote {len(paths)} files to {export}")


def _gt_vertices(gt: Optional[Path]):
    """The vertices of a --gt mesh (or None); a missing or unreadable file is a user error."""
    if gt is None:
        return None

    if not gt.is_file():
        raise UserError(f"--gt file {gt} does not exist.")
    from vggtface.evaluation import load_mesh
    return load_mesh(gt)["vertices"]


@app.command()
def report(
    workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", help="HTML file to write (default: WS/report.html for a local workspace)."),
    gt: Optional[Path] = typer.Option(None, "--gt", help="Ground-truth mesh with the template's vertices: adds the error in mm."),
) -> None:
    """One self-contained HTML page: configuration, stages, warnings, convergence, overlays, renders, texture."""
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    if out is None:
        if "://" in str(workspace) and not str(workspace).startswith("file://"):
            raise UserError(f"Workspace {workspace} is not a local folder; pass -o FILE for the report.")
        out = Path(str(workspace).removeprefix("file://")) / "report.html"
    from vggtface.report import write_report
    info = write_report(ws, out, _gt_vertices(gt))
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
    if views < 2:
        raise UserError(f"--views {views}: a capture needs at least 2 views.")
    if size < 32:
        raise UserError(f"--size {size}: images need at least 32 pixels a side.")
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
    run_demo(out, level=level, views=views, template=template or "procedural", sets=set_, seed=seed, echo=_echo, on_event=_printer())


MESH_FILE = "<ws>/mesh/<run>.zarr/files/mesh.ply"


@app.command("eval")
def eval_(
    mesh: Path = typer.Argument(..., help="Mesh to evaluate (PLY/OBJ)."),
    gt: Path = typer.Option(..., "--gt", help="Ground-truth mesh (PLY/OBJ), metres."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the metrics as JSON."),
    samples: int = typer.Option(20000, "--samples", min=100, help="Area-uniform chamfer samples per surface."),
) -> None:
    """Similarity-align MESH to GT; per-vertex error and chamfer in mm (per-vertex pairs only when
    both share the template; otherwise ICP)."""
    import json

    for p, what in ((mesh, "MESH"), (gt, "--gt")):
        if p.is_dir():
            raise UserError(f"{what} {p} is a folder; give a mesh file (.ply, .obj, .glb or .npz), e.g. {MESH_FILE}.")
        if not p.is_file():
            raise UserError(f"{what} file {p} does not exist.")
    from vggtface.evaluation import evaluate
    metrics = evaluate(mesh, gt, samples=samples)
    for key, value in metrics.items():
        _echo(f"{key:<28} {value:.4f}" if isinstance(value, float) else f"{key:<28} {value}")
    if json_out is not None:
        json_out.write_text(json.dumps(metrics, indent=1))


def _bench_summary(ep) -> str:
    """The first line of a benchmark module's docstring, without its ```vggtface bench NAME``:` prefix."""
    main = ep.load()
    line = ((sys.modules[main.__module__].__doc__ or "").strip().splitlines() or [ep.name])[0]
    return line.split(": ", 1)[1] if line.startswith("`") and ": " in line else line


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []})
def bench(ctx: typer.Context, name: str = typer.Argument(..., help="Benchmark: `vggtface bench help` lists them.")) -> None:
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
    code = eps[name].load()(list(ctx.args))
    raise typer.Exit(int(code or 0))


@app.command()
def batch(
    inputs: Optional[List[str]] = typer.Argument(None, help="Capture folders or videos, or one manifest (.csv with input,name,set columns, or text: INPUT [NAME] [--set ...] per line)."),
    workspace: Optional[str] = typer.Option(None, "-w", "--workspace", help="ROOT folder or fsspec URL (s3://...): capture NAME goes to ROOT/NAME."),
    executor: str = typer.Option("local", "--executor", "-e", help="local (processes on this machine) or ray (Ray actors; needs the optional extra: pip install 'vggtface\\[ray]')."),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster address (default: a local Ray instance)."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML configuration file for every capture."),
    set_: List[str] = typer.Option([], "--set", "-s", help=SET_HELP + " Applies to every capture; a manifest's per-capture --set comes after."),
    until: Optional[str] = typer.Option(None, help="Stop after this stage."),
    workers: List[str] = typer.Option([], "--workers", help="Workers per pool, e.g. cpu=3,geometry=1,uv=1 (default: from the resources)."),
    model_gpus: Optional[float] = typer.Option(None, "--model-gpus", help="GPUs declared per model worker (Ray; default: a share of one GPU, 0 without GPUs)."),
    retries: int = typer.Option(2, help="Times a capture whose worker died is run again."),
    strict: bool = typer.Option(False, "--strict", help="Exit 1 when any capture failed (default: report and exit 0)."),
    status: Optional[str] = typer.Option(None, "--status", metavar="ROOT", help="Print ROOT/batch.csv of an earlier batch and exit."),
) -> None:
    """Many captures, one workspace each (ROOT/NAME); model stages in long-lived workers; a summary in ROOT/batch.csv."""
    from vggtface.batch.command import batch_command
    code = batch_command(
        list(inputs or []), workspace, executor=executor, address=address, config=None if config is None else str(config),
        sets=set_, until=until, workers=workers, model_gpus=model_gpus, retries=retries, strict=strict, status=status,
        echo=_echo, err=lambda text: typer.echo(text, err=True),
    )
    raise typer.Exit(code)


def main(argv: list[str] | None = None) -> int:
    """Console entry point: user mistakes print one sentence and exit 2, no traceback."""
    import click
    import signal
    import threading

    previous = None
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        previous = signal.signal(signal.SIGINT, _on_sigint)  # typer would turn KeyboardInterrupt into a silent Exit(130)
    try:
        code = app(args=argv, prog_name="vggtface", standalone_mode=False)
        return code if isinstance(code, int) else 0
    except _Interrupted:
        typer.echo(_interrupt_line(), err=True)
        return 130
    except UserError as err:
        typer.echo(f"Error: {err}", err=True)
        return 2
    except click.exceptions.Exit as ex:
        return int(ex.exit_code or 0)
    except click.ClickException as err:
        err.show()
        return err.exit_code
    except click.exceptions.Abort:
        typer.echo("Aborted.", err=True)
        return 130
    except KeyboardInterrupt:
        typer.echo(_interrupt_line(), err=True)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


class _Interrupted(BaseException):
    """Ctrl-C, raised by our SIGINT handler (not a KeyboardInterrupt, which typer swallows)."""


def _on_sigint(signum, frame) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not break the clean-up
    raise _Interrupted()


def _interrupt_line() -> str:
    """One line: what was interrupted and what was kept."""
    done, running, ws = _PROGRESS["done"], _PROGRESS["running"], _PROGRESS["workspace"]
    kept = f"kept the complete stages {', '.join(done)}" if done else "no stage had completed"
    where = f" in {ws}" if ws else ""
    during = f" during stage {running} (its partial store was removed)" if running else ""
    return f"Interrupted{during}; {kept}{where}; re-run to resume."


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
