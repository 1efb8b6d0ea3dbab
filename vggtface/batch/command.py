"""What ``vggtface batch`` prints: a progress bar over captures and phases, a line per capture,
the end table, and ``--status ROOT`` (the table read back from ``ROOT/batch.csv``)."""

from __future__ import annotations

from typing import Any, Callable

from vggtface.batch.captures import captures_from_inputs
from vggtface.batch.plan import parse_workers
from vggtface.batch.run import run_batch
from vggtface.batch.summary import BatchSummary, format_table, read_csv
from vggtface.errors import UserError
from vggtface.progress import enabled


def print_status(root: str, echo: Callable[[str], None]) -> None:
    """``vggtface batch --status ROOT``: the table of ``ROOT/batch.csv``."""
    rows = read_csv(root)
    echo(f"{root}/batch.csv:")
    echo(format_table(rows))


class _Progress:
    """A rich progress bar over (captures x phases) on a terminal; plain lines otherwise."""

    def __init__(self, echo: Callable[[str], None], err: Callable[[str], None]):
        self.echo, self.err = echo, err
        self.bar = None
        self.task = None
        self.phases = 0
        self.done_phases: dict[str, int] = {}

    def __call__(self, kind: str, info: dict[str, Any]) -> None:
        if kind == "start":
            self.phases = len(info["phases"])
            workers = ", ".join(f"{k} x{v}" for k, v in info["workers"].items())
            self.echo(
                f"batch of {len(info['captures'])} captures into {info['root']} on {info['executor']} (workers: "
                f"{workers})"
            )
            for note in info.get("notes") or []:
                self.echo(f"  note: {note}")
            if enabled():
                from rich.console import Console
                from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

                self.bar = Progress(
                    TextColumn("  {task.description}"),
                    BarColumn(),
                    MofNCompleteColumn(),
                    TimeElapsedColumn(),
                    transient=True,
                    console=Console(stderr=True),
                )
                self.bar.start()
                self.task = self.bar.add_task("captures x phases", total=len(info["captures"]) * self.phases)
        elif kind == "phase":
            self.done_phases[info["capture"]] = self.done_phases.get(info["capture"], 0) + 1
            if self.bar is not None:
                self.bar.update(self.task, advance=1, description=f"{info['capture']}: {info['phase']} done")
            for note in info["answer"].get("warnings") or []:
                self.err(f"Warning: {info['capture']}: {note}")
        elif kind == "retry":
            self.err(
                f"Warning: {info['capture']}: the worker {info['worker']} was lost during {info['phase']}; running it "
                "again on a fresh worker."
            )
        elif kind == "capture":
            if self.bar is not None:
                left = self.phases - self.done_phases.get(info["name"], 0)
                if info["status"] == "failed" and left > 0:
                    self.bar.update(self.task, advance=left)
            what = info["error"] if info["status"] == "failed" else (info.get("mesh") or "")
            line = f"  {info['name']:<20} {info['status']:<7} {float(info['seconds']):7.1f} s  {what}"
            (self.bar.console.print(line, markup=False, highlight=False) if self.bar is not None else self.echo(line))
        elif kind == "end":
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


def batch_command(
    inputs: list[str],
    root: str | None,
    *,
    executor: str,
    address: str | None,
    config: str | None,
    sets: list[str],
    until: str | None,
    workers: list[str],
    model_gpus: float | None,
    retries: int,
    strict: bool,
    status: str | None,
    echo: Callable[[str], None],
    err: Callable[[str], None],
) -> int:
    """The body of ``vggtface batch``; returns the exit code (1 with ``strict`` and a failure)."""
    if status is not None:
        if inputs:
            raise UserError("--status ROOT reads a finished batch: give no INPUTS with it.")
        print_status(status, echo)
        return 0
    if root is None:
        raise UserError("Give the batch root with -w ROOT (a folder or fsspec URL; each capture goes to ROOT/NAME).")
    captures = captures_from_inputs(inputs or [])
    progress = _Progress(echo, err)
    try:
        summary: BatchSummary = run_batch(
            captures,
            root,
            config=config,
            sets=sets,
            executor=executor,
            address=address,
            workers=parse_workers(workers),
            model_gpus=model_gpus,
            retries=retries,
            until=until,
            on_event=progress,
        )
    finally:
        progress.close()
    echo(format_table(summary.rows))
    cached = [r for r in summary.rows if r["status"] == "cached"]
    if cached and not any(r["status"] == "done" for r in summary.rows):
        echo(f"nothing recomputed: every stage of the {len(cached)} finished captures was cached")
    loads = {}
    for w in summary.workers:
        for kind, n in w["loads"].items():
            loads.setdefault(kind, []).append(n)
    if loads:
        echo("model loads per worker: " + ", ".join(f"{k} {'/'.join(map(str, v))}" for k, v in sorted(loads.items())))
    echo(f"summary: {summary.root.rstrip('/')}/batch.csv ({summary.seconds:.1f} s)")
    if summary.failed:
        err(
            f"{len(summary.failed)} of {len(summary.rows)} captures failed: "
            f"{', '.join(r['name'] for r in summary.failed)}."
        )
        return 1 if strict else 0
    return 0
