"""The batch summary: one row per capture, ``ROOT/batch.csv``, and the table printed at the end.

Row fields (``batch.csv`` columns, in order): ``name``, ``status`` (``done``: something ran,
``cached``: every stage was already stored, ``failed``), ``attempts`` (tries of the capture,
more than 1 after a lost worker), ``seconds`` (wall time in this batch), ``s_<stage>`` (the
seconds each stage's artifact took to compute, from its attrs, also when it was cached),
``ran`` (the stages computed in this batch, space-separated), ``rmse_px`` (the solve's
reprojection RMSE after solving, pixels), ``warnings`` (the solve's and other stages' warnings,
``" | "``-separated), ``mesh`` (path or URL of mesh.ply), ``workspace``, ``input``, ``error``
(the one sentence of a failed capture).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from typing import Any

from vggtface.errors import UserError
from vggtface.stages import ORDER

CSV_NAME = "batch.csv"
COLUMNS: list[str] = [
    "name",
    "status",
    "attempts",
    "seconds",
    *(f"s_{s}" for s in ORDER),
    "ran",
    "rmse_px",
    "warnings",
    "mesh",
    "workspace",
    "input",
    "error",
]


@dataclass
class BatchSummary:
    """What :func:`vggtface.batch.run_batch` returns.

    ``rows``: one dict per capture of this batch (``batch.csv`` columns, see the module
    docstring). ``workers``: per worker its ``id``, ``pool``, ``pids`` (more than one after a
    restart), ``tasks``, ``loads`` (model kind -> loads, summed over its processes) and
    ``start_seconds``. ``timeline``: per task ``capture``, ``phase``, ``pool``, ``worker``,
    ``start``/``end`` (seconds since the batch began, as the scheduler saw them) and
    ``worker_seconds`` (the task's own time inside the worker), ``cpu_seconds`` (the worker's
    CPU time during the task). ``seconds``: wall time.
    """

    root: str
    executor: str
    rows: list[dict[str, Any]] = field(default_factory=list)
    workers: list[dict[str, Any]] = field(default_factory=list)
    timeline: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] == "failed"]

    @property
    def all_cached(self) -> bool:
        return bool(self.rows) and all(r["status"] == "cached" for r in self.rows)

    def row(self, name: str) -> dict[str, Any]:
        for r in self.rows:
            if r["name"] == name:
                return r
        raise KeyError(name)


def _fs(root: str):
    import fsspec

    fs, path = fsspec.core.url_to_fs(root)
    return fs, path.rstrip("/")


def to_csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in COLUMNS})
    return buf.getvalue()


def read_csv(root: str) -> list[dict[str, str]]:
    """The rows of ``ROOT/batch.csv`` (strings); a UserError when there is none."""
    fs, path = _fs(root)
    target = f"{path}/{CSV_NAME}"
    try:
        text = fs.cat_file(target).decode("utf-8")
    except (FileNotFoundError, OSError):
        raise UserError(f"{root} has no {CSV_NAME}; run `vggtface batch INPUTS... -w {root}` first.") from None
    return list(csv.DictReader(io.StringIO(text)))


def write_csv(root: str, rows: list[dict[str, Any]]) -> None:
    """Write ``ROOT/batch.csv``: the rows of this batch, after the earlier rows of captures this
    batch did not touch (so the file describes every capture ever run under ROOT)."""
    fs, path = _fs(root)
    target = f"{path}/{CSV_NAME}"
    try:
        old = read_csv(root)
    except UserError:
        old = []
    names = {r["name"] for r in rows}
    merged = [r for r in old if r.get("name") not in names] + rows
    fs.makedirs(path, exist_ok=True)
    fs.pipe_file(target, to_csv(merged).encode("utf-8"))


def _fmt_seconds(value: Any) -> str:
    if value in (None, ""):
        return ""
    return f"{float(value):.1f}"


def format_table(rows: list[dict[str, Any]]) -> str:
    """The end-of-batch table: name, status, tries, wall seconds, RMSE, what ran, mesh or error;
    each column as wide as its longest cell, two spaces between columns."""
    header = ["capture", "status", "tries", "seconds", "rmse px", "ran", "mesh / error"]
    right = {2, 3, 4}  # numbers are right-aligned
    cells = []
    for r in rows:
        rmse = "" if r.get("rmse_px") in (None, "") else f"{float(r['rmse_px']):.3f}"
        ran = r.get("ran") or ("(all cached)" if r.get("status") == "cached" else "")
        if ran and set(ran.split()) >= set(ORDER):
            ran = "all stages"
        tail = r.get("error") if r.get("status") == "failed" else r.get("mesh", "")
        seconds = _fmt_seconds(r.get("seconds"))
        tries = str(r.get("attempts", ""))
        cells.append([str(r["name"]), str(r["status"]), tries, seconds, rmse, ran, str(tail or "")])
    widths = [max(len(c[i]) for c in [header, *cells]) for i in range(len(header))]

    def line(values: list[str]) -> str:
        parts = [v.rjust(widths[i]) if i in right else v.ljust(widths[i]) for i, v in enumerate(values)]
        return "  ".join(parts).rstrip()

    lines = [line(header)]
    for r, c in zip(rows, cells):
        lines.append(line(c))
        if r.get("warnings"):
            lines.append(" " * (widths[0] + 2) + f"warnings: {r['warnings']}")
    counts = {s: sum(1 for r in rows if r.get("status") == s) for s in ("done", "cached", "failed")}
    lines.append(f"{len(rows)} captures: {counts['done']} done, {counts['cached']} cached, {counts['failed']} failed")
    return "\n".join(lines)
