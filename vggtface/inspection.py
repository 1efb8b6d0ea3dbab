"""Plain-text summaries of a workspace's stage artifacts (``vggtface inspect WS [STAGE]``).

For every stage in pipeline order the summary shows the artifact named by
``<stage>/current.json`` (plugin, fingerprint, seconds, created, params, upstream
fingerprints, every array with shape / dtype / range, stored files, the solver report) and
lists the other complete runs of that stage. The text has no markup, so it reads the same
in a terminal and when piped.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any, Iterable

import numpy as np

from vggtface.errors import UserError
from vggtface.stages import ORDER

if TYPE_CHECKING:  # pragma: no cover
    from vggtface.artifacts import Artifact, Workspace

CHUNK_BYTES = 16 * 1024 * 1024
"""Arrays larger than this are reduced block by block along their first axis."""

_STANDARD_ATTRS = (
    "stage",
    "plugin",
    "plugin_version",
    "params",
    "inputs",
    "fingerprint",
    "vggtface_version",
    "created",
    "seconds",
    "complete",
    "report",
)
_INDENT = "  "
_MAX_ATTR_CHARS = 240


def check_stages(stages: Iterable[str] | None) -> list[str]:
    """The requested stage names in pipeline order (all when ``None``); unknown names raise."""
    if stages is None:
        return list(ORDER)
    wanted = list(stages)
    unknown = [s for s in wanted if s not in ORDER]
    if unknown:
        raise UserError(f"Unknown stage '{unknown[0]}'; choose one of: {', '.join(ORDER)}.")
    return [s for s in ORDER if s in wanted]


# -- array statistics -------------------------------------------------------------------------


def _array_node(art: "Artifact", name: str):
    """The lazy zarr array behind ``art[name]``."""
    return art.array(name)


def _blocks(art: "Artifact", name: str, node=None) -> Iterable[np.ndarray]:
    """The array ``name`` as consecutive blocks along axis 0, each at most ~CHUNK_BYTES."""
    if node is None or node.ndim == 0:
        yield art[name]
        return
    shape = tuple(node.shape)
    row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(node.dtype).itemsize
    if shape[0] * row_bytes <= CHUNK_BYTES:
        yield np.asarray(node[...])
        return
    step = max(1, CHUNK_BYTES // max(1, row_bytes))
    for start in range(0, shape[0], step):
        yield np.asarray(node[start : start + step])


def array_stats(art: "Artifact", name: str) -> dict[str, Any]:
    """Shape, dtype and value summary of one array, computed block by block.

    Returns ``{"shape", "dtype", "size"}`` plus, for bool arrays, ``true`` (count of True);
    for numeric arrays ``min``/``max`` over the finite values and ``nonfinite`` (count of
    NaN/inf); ``min``/``max`` are ``None`` when the array has no finite value.
    """
    node = _array_node(art, name)
    if node is not None:
        shape, dtype = tuple(node.shape), np.dtype(node.dtype)
    else:
        arr = art[name]
        shape, dtype = arr.shape, arr.dtype
    size = int(np.prod(shape, dtype=np.int64))
    out: dict[str, Any] = {"shape": shape, "dtype": dtype, "size": size}
    if size == 0:
        return out
    if dtype == np.bool_:
        out["true"] = int(sum(int(np.count_nonzero(b)) for b in _blocks(art, name, node)))
        return out
    if dtype.kind not in "iufb":
        return out
    lo, hi, bad = None, None, 0
    for block in _blocks(art, name, node):
        if dtype.kind == "f":
            finite = np.isfinite(block)
            n_bad = int(block.size - np.count_nonzero(finite))
            if n_bad:
                bad += n_bad
                block = block[finite]
        if block.size == 0:
            continue
        b_lo, b_hi = block.min(), block.max()
        lo = b_lo if lo is None else min(lo, b_lo)
        hi = b_hi if hi is None else max(hi, b_hi)
    out["min"] = None if lo is None else lo.item()
    out["max"] = None if hi is None else hi.item()
    out["nonfinite"] = bad
    return out


def _fmt_number(x: Any) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return str(x)


def stats_columns(stats: dict[str, Any]) -> tuple[str, str, str]:
    """(dtype, ``[shape]``, value summary) of :func:`array_stats` output."""
    dtype = np.dtype(stats["dtype"]).name
    shape = "[" + ",".join(str(s) for s in stats["shape"]) + "]"
    size = stats["size"]
    if size == 0:
        return dtype, shape, "empty"
    if "true" in stats:
        pct = 100.0 * stats["true"] / size
        return dtype, shape, f"true {stats['true']}/{size} ({pct:.1f}%)"
    if "min" not in stats:
        return dtype, shape, ""
    if stats["min"] is None:
        return dtype, shape, "no finite values"
    text = f"range [{_fmt_number(stats['min'])}, {_fmt_number(stats['max'])}]"
    if stats.get("nonfinite"):
        text += f"  non-finite {stats['nonfinite']}"
    return dtype, shape, text


# -- attrs ------------------------------------------------------------------------------------


def _short(value: Any, limit: int = _MAX_ATTR_CHARS) -> str:
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True, default=str)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kv_lines(mapping: dict[str, Any], indent: str) -> list[str]:
    if not mapping:
        return [indent + "(none)"]
    width = max(len(str(k)) for k in mapping)
    return [f"{indent}{str(k):<{width}}  {_short(v)}" for k, v in sorted(mapping.items())]


def input_fingerprints(inputs: Any) -> dict[str, str]:
    """``attrs['inputs']`` as stage -> fingerprint, whatever nesting the runner used."""
    out: dict[str, str] = {}
    if isinstance(inputs, dict):
        for stage, value in inputs.items():
            if isinstance(value, dict):
                value = value.get("fingerprint", _short(value))
            out[str(stage)] = str(value)
    elif isinstance(inputs, (list, tuple)):
        for i, value in enumerate(inputs):
            out[str(i)] = str(value)
    return out


def _report_lines(report: Any, indent: str) -> list[str]:
    text = json.dumps(report, indent=2, sort_keys=False, default=str)
    return [indent + line for line in text.splitlines()]


def _file_lines(art: "Artifact", indent: str) -> list[str]:
    names = art.files()
    if not names:
        return []
    fs = art.workspace.fs
    lines = [f"{_INDENT}files"]
    for rel in names:
        try:
            size = int(fs.size(f"{art.path}/files/{rel}"))
            lines.append(f"{indent}{rel}  ({_fmt_bytes(size)})")
        except Exception:  # noqa: BLE001 - size is decoration only
            lines.append(f"{indent}{rel}")
    return lines


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n} B"  # pragma: no cover


# -- blocks -----------------------------------------------------------------------------------


def _runs_lines(ws: "Workspace", stage: str, current_fp: str | None) -> list[str]:
    runs = ws.runs(stage)
    if not runs:
        return []
    lines = [f"{_INDENT}runs ({len(runs)} complete; * = current)"]
    width = max(len(fp) for fp in runs)
    for fp in runs:
        mark = "*" if fp == current_fp else " "
        try:
            attrs = ws.open(stage, fp).attrs
        except Exception:  # noqa: BLE001 - a vanished store is just listed
            attrs = {}
        seconds = attrs.get("seconds")
        sec = f"{float(seconds):.3f} s" if isinstance(seconds, (int, float)) else "? s"
        params = _short(attrs.get("params", {}), 120)
        lines.append(
            f"{_INDENT * 2}{mark} "
            f"{fp:<{width}}  {attrs.get('plugin', '?')}  {attrs.get('created', '?')}  {sec}  params {params}"
        )
    return lines


def stage_block(ws: "Workspace", stage: str) -> str:
    """The text block of one stage (``not run`` when it has no complete current artifact)."""
    art = ws.current(stage)
    lines = [f"== {stage} =="]
    if art is None:
        rec = ws.current_record(stage)
        if rec is not None and rec.get("fingerprint"):
            lines.append(f"{_INDENT}not run (current.json names {rec['fingerprint']}, which is missing or incomplete)")
        else:
            lines.append(f"{_INDENT}not run")
        lines += _runs_lines(ws, stage, None)
        return "\n".join(lines)

    attrs = art.attrs
    version = attrs.get("plugin_version")
    plugin = str(attrs.get("plugin", "?")) + (f" (version {version})" if version is not None else "")
    seconds = attrs.get("seconds")
    head = {
        "plugin": plugin,
        "fingerprint": art.fingerprint,
        "seconds": f"{float(seconds):.3f}" if isinstance(seconds, (int, float)) else "?",
        "created": attrs.get("created", "?"),
        "store": ws.display(art.path),
    }
    if "vggtface_version" in attrs:
        head["vggtface"] = attrs["vggtface_version"]
    width = max(len(k) for k in head)
    lines += [f"{_INDENT}{k:<{width}}  {v}" for k, v in head.items()]

    lines.append(f"{_INDENT}params")
    params = attrs.get("params", {})
    lines += _kv_lines(params if isinstance(params, dict) else {"value": params}, _INDENT * 2)

    lines.append(f"{_INDENT}inputs")
    inputs = input_fingerprints(attrs.get("inputs", {}))
    lines += _kv_lines(inputs, _INDENT * 2)

    names = art.names()
    lines.append(f"{_INDENT}arrays")
    if names:
        rows = [(name, *stats_columns(array_stats(art, name))) for name in names]
        widths = [max(len(r[i]) for r in rows) for i in range(3)]
        for name, dtype, shape, value in rows:
            line = f"{name:<{widths[0]}}  {dtype:<{widths[1]}}  {shape:<{widths[2]}}  {value}"
            lines.append(_INDENT * 2 + line.rstrip())
    else:
        lines.append(f"{_INDENT * 2}(none)")

    lines += _file_lines(art, _INDENT * 2)

    if "report" in attrs:
        lines.append(f"{_INDENT}report")
        lines += _report_lines(attrs["report"], _INDENT * 2)

    extra = {k: v for k, v in attrs.items() if k not in _STANDARD_ATTRS}
    if extra:
        lines.append(f"{_INDENT}attrs")
        lines += _kv_lines(extra, _INDENT * 2)

    lines += _runs_lines(ws, stage, art.fingerprint)
    return "\n".join(lines)


def summarize(workspace: "Workspace", stage: str | None = None) -> str:
    """Text summary of every stage (pipeline order), or of ``stage`` only.

    Array ranges are min/max over finite values (bool arrays: count of True). Raises
    :class:`UserError` for an unknown stage or a workspace that does not exist.
    """
    stages = check_stages(None if stage is None else [stage])
    if not workspace.exists():
        raise UserError(f"Workspace {workspace.url} does not exist; run `vggtface run INPUT -w {workspace.url}` first.")
    blocks = [stage_block(workspace, s) for s in stages]
    total = 0.0
    done = 0
    for s in stages:
        art = workspace.current(s)
        if art is not None and isinstance(art.attrs.get("seconds"), (int, float)):
            total += float(art.attrs["seconds"])
            done += 1
    head = f"workspace {workspace.display(workspace.root)}"
    foot = f"{done} of {len(stages)} stage(s) with a current artifact, {total:.3f} s in total"
    return "\n\n".join([head, *blocks, foot]) + "\n"
