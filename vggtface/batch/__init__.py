"""Many captures in one call: ``vggtface batch`` and its Python API.

    from vggtface.batch import Capture, run_batch, read_status

    summary = run_batch(
        [Capture("/data/subj01"), Capture("/data/subj02.mp4", name="s02", sets=["solve.lam=3"])],
        "s3://bucket/study",                  # or a local folder: one workspace per capture
        sets=["geometry.device=cuda"],        # for every capture
        executor="ray",                       # or "local" (processes, no Ray needed)
    )
    for row in summary.rows:                  # also in ROOT/batch.csv
        print(row["name"], row["status"], row["rmse_px"], row["mesh"] or row["error"])

See :func:`run_batch` for the parameters, :mod:`vggtface.batch.plan` for how stages are
scheduled onto worker pools, and :mod:`vggtface.batch.summary` for the summary's columns.
"""

from vggtface.batch.captures import Capture, captures_from_inputs, read_manifest
from vggtface.batch.plan import MODEL_STAGES, phases
from vggtface.batch.run import run_batch
from vggtface.batch.summary import COLUMNS, BatchSummary, format_table, read_csv

read_status = read_csv
"""The rows of ``ROOT/batch.csv`` (what ``vggtface batch --status ROOT`` prints)."""

__all__ = [
    "BatchSummary",
    "COLUMNS",
    "Capture",
    "MODEL_STAGES",
    "captures_from_inputs",
    "format_table",
    "phases",
    "read_manifest",
    "read_status",
    "run_batch",
]
