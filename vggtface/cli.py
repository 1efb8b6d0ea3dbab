"""The ``vggtface`` command line (typer).

Heavy modules (torch, pycolmap, model code, zarr) are imported inside the commands, so
``vggtface --help`` and ``vggtface plugins`` answer quickly. A user mistake raises
:class:`vggtface.plugin.UserError`; :func:`main` prints its one sentence and exits with 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from vggtface.errors import UserError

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


def _config(config: Optional[Path], sets: List[str]) -> dict:
    from vggtface.config import load_toml, merge, parse_overrides

    layers = []
    if config is not None:
        layers.append(load_toml(config))
    layers.append(parse_overrides(sets or []))
    return merge({}, *layers)


def _printer(verbose: bool = True):
    def on_event(stage: str, outcome, message: str) -> None:
        if not verbose:
            return
        if outcome is None:
            from vggtface.progress import enabled

            if enabled():
                typer.echo(f"  {stage:<9} running ...", err=True)
            return
        secs = f"{outcome.seconds:8.2f} s" if outcome.status == "ran" else "  cached  "
        _echo(f"  {stage:<9} {outcome.plugin:<16} {secs}  {outcome.fingerprint}")

    return on_event


def _input_path(input: str) -> str:
    if "://" in input:
        return input
    path = Path(input)
    if not path.exists():
        raise UserError(f"Input {input} does not exist; give a folder of photos, a list of photos or a video file.")
    return str(path.resolve())


def _report_outputs(workspace) -> None:
    mesh = workspace.current("mesh")
    if mesh is not None:
        for name in mesh.files():
            if name.startswith("mesh."):
                _echo(f"  output: {mesh.file_path(name)}")


@app.command()
def run(
    input: str = typer.Argument(..., help="Folder of photos, or a video file."),
    workspace: str = typer.Option(..., "-w", "--workspace", help="Workspace directory or fsspec URL."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML configuration file."),
    set_: List[str] = typer.Option([], "--set", "-s", help=SET_HELP),
    until: Optional[str] = typer.Option(None, help="Stop after this stage."),
    force: List[str] = typer.Option([], help="Re-run this stage even if cached (repeatable)."),
) -> None:
    """Run the whole pipeline on INPUT; cached stages are reused."""
    from vggtface.config import merge
    from vggtface.pipeline import Pipeline
    from vggtface.stages import ORDER

    cfg = merge(_config(config, set_), {"frames": {"input": _input_path(input)}})
    stages = ORDER if until is None else ORDER[: _stage_index(until) + 1]
    pipe = Pipeline(workspace, cfg, on_event=_printer())
    pipe.run(stages, force=set(force))
    _report_outputs(pipe.workspace)


def _stage_index(stage: str) -> int:
    from vggtface.stages import ORDER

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
    from vggtface.artifacts import Workspace
    from vggtface.pipeline import Pipeline

    _stage_index(stage)
    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    sets = [s if "." in s.split("=", 1)[0] or "=" not in s else f"{stage}.{s}" for s in set_]
    if plugin:
        sets = [f"{stage}={plugin}"] + sets
    pipe = Pipeline.from_workspace(ws, _config(config, sets), on_event=_printer())
    pipe.run_stage(stage, force=force)


@stage_app.command("list")
def stage_list(workspace: str = typer.Option(..., "-w", "--workspace", help="Workspace directory or fsspec URL.")) -> None:
    """Status, plugin, fingerprint and seconds of every stage."""
    from vggtface.artifacts import Workspace
    from vggtface.pipeline import stage_table

    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    _echo(f"{'stage':<10}{'status':<10}{'plugin':<18}{'fingerprint':<18}{'seconds':>9}{'runs':>6}")
    for row in stage_table(ws):
        secs = "" if row["seconds"] is None else f"{row['seconds']:.2f}"
        _echo(f"{row['stage']:<10}{row['status']:<10}{row['plugin']:<18}{row['fingerprint']:<18}{secs:>9}{row['runs']:>6}")


@app.command()
def plugins(stage: Optional[str] = typer.Argument(None, help="Only this stage.")) -> None:
    """Installed plugins, their params and licences, and why one cannot run."""
    from vggtface import registry
    from vggtface.stages import ORDER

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
            status = "ok" if not why else f"unavailable: {why}"
            _echo(f"  {info.name:<18} v{cls.version:<6} {cls.summary}")
            if cls.licence:
                _echo(f"      licence: {cls.licence}")
            _echo(f"      status: {status}")
            for field, spec in cls.Params.model_fields.items():
                default = spec.get_default(call_default_factory=True)
                ann = getattr(spec.annotation, "__name__", str(spec.annotation)).replace("typing.", "")
                _echo(f"      {field} ({ann}) = {default!r}  {spec.description or ''}")


@app.command()
def inspect(
    workspace: str = typer.Argument(..., help="Workspace directory or fsspec URL."),
    stage: Optional[str] = typer.Argument(None, help="Only this stage."),
    export: Optional[Path] = typer.Option(None, "--export", help="Write PNG views and PLY point clouds here."),
) -> None:
    """Summaries of the artifacts (arrays, ranges, attrs, timings); --export writes PNG/PLY views."""
    from vggtface.artifacts import Workspace
    from vggtface.export import export as export_views
    from vggtface.inspect import summarize

    ws = Workspace(workspace)
    if not ws.exists():
        raise UserError(f"Workspace {workspace} does not exist; create it with `vggtface run INPUT -w {workspace}`.")
    if stage is not None:
        _stage_index(stage)
    _echo(summarize(ws, stage))
    if export is not None:
        paths = export_views(ws, export, None if stage is None else [stage])
        _echo(f"wrote {len(paths)} files to {export}")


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
    from vggtface.demo import make_synthetic_capture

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
    from vggtface.demo import run_demo

    run_demo(out, level=level, views=views, template=template or "procedural", sets=set_, seed=seed, echo=_echo, on_event=_printer())


@app.command("eval")
def eval_(
    mesh: Path = typer.Argument(..., help="Mesh to evaluate (PLY/OBJ)."),
    gt: Path = typer.Option(..., "--gt", help="Ground-truth mesh (PLY/OBJ), metres."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the metrics as JSON."),
) -> None:
    """Similarity-align MESH to GT; per-vertex error and chamfer in mm."""
    import json

    from vggtface.evaluation import evaluate

    for p, what in ((mesh, "MESH"), (gt, "--gt")):
        if not p.is_file():
            raise UserError(f"{what} file {p} does not exist.")
    metrics = evaluate(mesh, gt)
    for key, value in metrics.items():
        _echo(f"{key:<28} {value:.4f}" if isinstance(value, float) else f"{key:<28} {value}")
    if json_out is not None:
        json_out.write_text(json.dumps(metrics, indent=1))


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []})
def bench(ctx: typer.Context, name: str = typer.Argument(..., help="Benchmark: synthetic or vggt.")) -> None:
    """Benchmark tables (solvers on synthetic captures; VGGT speed and memory). Extra args go to it."""
    from importlib.metadata import entry_points

    eps = {ep.name: ep for ep in entry_points(group="vggtface.bench")}
    if name not in eps:
        raise UserError(f"Unknown benchmark '{name}'; available: {', '.join(sorted(eps)) or 'none'}.")
    code = eps[name].load()(list(ctx.args))
    raise typer.Exit(int(code or 0))


def main(argv: list[str] | None = None) -> int:
    """Console entry point: user mistakes print one sentence and exit 2, no traceback."""
    import click

    try:
        app(args=argv, prog_name="vggtface", standalone_mode=False)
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
        typer.echo("Interrupted; completed stages are kept, re-run to resume.", err=True)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
