"""The captures of a batch: from folders and videos on the command line, or from a manifest.

A manifest is one text file given as the only INPUT:

- ``.csv``: a header row with an ``input`` column and optional ``name`` and ``set`` columns;
  ``set`` holds ``stage.param=value`` overrides separated by ``;`` or spaces.
- ``.txt`` / ``.lst`` / anything else: one capture per line, ``INPUT [NAME] [--set X=Y ...]``
  (shell quoting); blank lines and lines starting with ``#`` are skipped.

Relative paths in a manifest are read from the manifest's folder. A capture's name (its
workspace is ``ROOT/<name>``) defaults to the stem of its folder or video; repeated names get
``-2``, ``-3`` ... in the order given.
"""

from __future__ import annotations

import csv
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from vggtface.errors import UserError

MANIFEST_EXTS = (".csv", ".txt", ".lst", ".tsv")
_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass
class Capture:
    """One subject of a batch: its input (folder of photos, video, or URL), its workspace name
    under ROOT, and ``--set`` overrides that apply to it only (after the batch's own)."""

    input: str
    name: str = ""
    sets: list[str] = field(default_factory=list)


def _check_name(name: str, where: str) -> str:
    if not _NAME_OK.match(name):
        raise UserError(
            f"{where}: the capture name '{name}' is not usable as a folder name; use letters, digits, '.', '_' or '-' "
            "(starting with a letter or digit)."
        )
    return name


def default_name(input: str) -> str:
    """A workspace name from an input: the folder's name or the video's stem, made folder-safe."""
    base = input.rstrip("/").rsplit("/", 1)[-1]
    stem = Path(base).stem if Path(base).suffix else base
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._-")
    return safe or "capture"


def _resolve(input: str, base: Path | None) -> str:
    if "://" in input:
        return input
    path = Path(input).expanduser()
    if base is not None and not path.is_absolute():
        path = base / path
    return str(path.resolve())


def read_manifest(path: str | Path) -> list[Capture]:
    """The captures listed in a manifest file (see the module docstring)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"The manifest {p} does not exist; give a CSV or text file with one capture per line.")
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (spreadsheets' CSV) is not part of the header
    except UnicodeDecodeError as exc:
        raise UserError(
            f"The manifest {p} is not UTF-8 text ({exc.reason} at byte {exc.start}); save it as UTF-8 (CSV UTF-8)."
        ) from None
    base = p.resolve().parent
    out: list[Capture] = []
    if p.suffix.lower() in (".csv", ".tsv"):
        rows = list(csv.DictReader(text.splitlines(), delimiter="\t" if p.suffix.lower() == ".tsv" else ","))
        header = [h.strip() for h in (rows[0].keys() if rows else [])]
        if rows and "input" not in header:
            raise UserError(
                f"The manifest {p} has no 'input' column (its header is: {', '.join(header)}); add one naming each "
                "capture's folder or video."
            )
        for i, row in enumerate(rows, start=2):
            row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
            if not row.get("input"):
                continue
            sets = [s for s in re.split(r"[;\s]+", row.get("set", "")) if s]
            name = row.get("name", "")
            out.append(Capture(_resolve(row["input"], base), _check_name(name, f"{p} line {i}") if name else "", sets))
    else:
        for i, line in enumerate(text.splitlines(), start=1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            try:
                tokens = shlex.split(line)
            except ValueError as exc:
                raise UserError(f"{p} line {i} cannot be read ({exc}); quote paths with spaces.") from None
            inp, rest = tokens[0], tokens[1:]
            name, sets = "", []
            j = 0
            while j < len(rest):
                tok = rest[j]
                if tok in ("--set", "-s"):
                    if j + 1 >= len(rest):
                        raise UserError(f"{p} line {i}: --set needs a value like stage.param=value.")
                    sets.append(rest[j + 1])
                    j += 2
                elif tok.startswith("--set="):
                    sets.append(tok[len("--set=") :])
                    j += 1
                elif not name:
                    name = _check_name(tok, f"{p} line {i}")
                    j += 1
                else:
                    raise UserError(
                        f"{p} line {i}: unexpected '{tok}'; a line is INPUT [NAME] [--set stage.param=value ...]."
                    )
            out.append(Capture(_resolve(inp, base), name, sets))
    if not out:
        raise UserError(f"The manifest {p} lists no capture; write one capture folder or video per line.")
    return out


def captures_from_inputs(inputs: Sequence[str]) -> list[Capture]:
    """Captures from the CLI's INPUTS: one manifest file, or capture folders / videos / URLs."""
    if not inputs:
        raise UserError("No input was given: pass capture folders or videos, or one manifest file (CSV or text).")
    if len(inputs) == 1 and "://" not in inputs[0] and Path(inputs[0]).suffix.lower() in MANIFEST_EXTS:
        return read_manifest(inputs[0])
    return [Capture(_resolve(i, None)) for i in inputs]


def normalise(captures: Iterable[Capture | str]) -> list[Capture]:
    """Captures with absolute inputs and unique names (repeats get ``-2``, ``-3`` ...)."""
    caps = [Capture(i) if isinstance(i, str) else Capture(i.input, i.name, list(i.sets)) for i in captures]
    explicit: set[str] = set()
    for cap in caps:
        cap.input = _resolve(cap.input, None)
        if cap.name:
            _check_name(cap.name, f"capture {cap.input}")
            if cap.name in explicit:
                raise UserError(
                    f"Two captures are named '{cap.name}'; give each capture its own name (one workspace each)."
                )
            explicit.add(cap.name)
    seen: set[str] = set(explicit)
    for cap in caps:
        if cap.name:
            continue
        base = default_name(cap.input)
        name, k = base, 1
        while name in seen:
            k += 1
            name = f"{base}-{k}"
        seen.add(name)
        cap.name = name
    return caps


def dedupe(captures: Sequence[Capture]) -> tuple[list[Capture], list[str]]:
    """The captures with each (input, settings) once, the first one kept, and one line per
    capture left out: the same input with the same settings would compute the same workspace
    twice. The same input with other settings stays (a comparison of settings)."""
    kept: list[Capture] = []
    first: dict[tuple[str, tuple[str, ...]], Capture] = {}
    notes: list[str] = []
    for cap in captures:
        key = (cap.input, tuple(cap.sets))
        if key in first:
            notes.append(
                f"{cap.input} is given twice with the same settings (captures '{first[key].name}' and '{cap.name}'): "
                f"it is computed once, in '{first[key].name}'."
            )
            continue
        first[key] = cap
        kept.append(cap)
    return kept, notes


def workspace_url(root: str, name: str) -> str:
    """``ROOT/<name>`` for a local folder or an fsspec URL."""
    if "://" in root:
        return root.rstrip("/") + "/" + name
    return str(Path(root).expanduser().resolve() / name)
