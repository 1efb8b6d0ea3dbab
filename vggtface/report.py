"""``vggtface report WS``: one self-contained HTML page of a workspace (no network needed).

Sections (ids in brackets): configuration [config] (each current artifact's plugin and params,
as TOML), stages [stages] (plugin, version, seconds, a one-line summary), warnings [warnings],
solve convergence [convergence] (cost per iteration per round when the solver recorded it in
``rounds[r].cost_history``, else each round's cost before and after, as an inline SVG plot),
confidence [confidence] (the solved mesh coloured by the per-vertex confidence; by the error in
mm when a ground truth is given), overlays [overlays] (solve overlays and face-range depth
maps), mesh quality [quality], texture [texture]. Images are embedded as data URIs (JPEG for
photos and overlays, PNG for renders and plots), so the page opens anywhere as one file.
"""

from __future__ import annotations

import base64
import html
import io
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vggtface.config import to_toml
from vggtface.errors import UserError
from vggtface.evaluation import per_vertex_error_mm
from vggtface.export import contact_sheet
from vggtface.imaging import resize_rgb
from vggtface.overlays import face_depth, render_values, solve_overlay
from vggtface.stages import ORDER

if TYPE_CHECKING:  # pragma: no cover
    from vggtface.artifacts import Artifact, Workspace

SECTIONS = ("config", "stages", "warnings", "convergence", "confidence", "overlays", "quality", "texture")


def _data_uri(image: np.ndarray, fmt: str = "png", quality: int = 85) -> str:
    from PIL import Image

    buf = io.BytesIO()
    img = Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8))
    if fmt == "jpeg":
        img.convert("RGB").save(buf, format="JPEG", quality=quality)
    else:
        img.save(buf, format="PNG", compress_level=3)
    return f"data:image/{fmt};base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _img(image: np.ndarray, alt: str, fmt: str = "png", width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    return (
        f'<figure><img src="{_data_uri(image, fmt)}" '
        f'alt="{html.escape(alt)}"{w}><figcaption>{html.escape(alt)}</figcaption></figure>'
    )


def stage_summary(stage: str, art: "Artifact") -> str:
    """One line of what a stage produced (numbers a user checks first)."""
    a = art.attrs
    try:
        if stage == "template":
            return f"{art.shape('vertices')[0]} vertices, {art.shape('faces')[0]} faces"
        if stage == "frames":
            v, s = art.shape("images")[:2]
            return f"{v} views, {s} px crops"
        if stage == "geometry":
            v, h, w = art.shape("depth")
            return f"{v} depth maps at {w} x {h}"
        if stage == "uv":
            v, h, w = art.shape("mask")
            return f"{v} UV maps at {w} x {h}" + (", with occluder masks" if "occluder" in art else "")
        if stage == "tracks":
            vis = art["visible"]
            return f"{int(vis.sum())} visible tracks ({100 * vis.mean():.0f} % of views x vertices)"
        if stage == "fusion":
            return f"{int(art['seen'].sum())} of {art.shape('seen')[0]} vertices seen"
        if stage == "solve":
            r = a.get("report") or {}
            rm = r.get("rmse_px") or {}
            b, f = rm.get("before"), rm.get("after")
            rmse = (
                f"RMSE {b:.2f} -> {f:.2f} px, " if isinstance(b, (int, float)) and isinstance(f, (int, float)) else ""
            )
            conf = f", mean confidence {float(np.mean(art['confidence'])):.2f}" if "confidence" in art else ""
            return f"{rmse}{r.get('iterations', '?')} iterations, {r.get('tracks_used', '?')} tracks used{conf}"
        if stage == "mesh":
            q = a.get("quality") or {}
            extra = (
                (
                    f"; {q['self_intersecting_faces']} self-intersecting, {q['flipped_faces']} flipped, "
                    f"area x{q['area_ratio']:.3f} of the template"
                )
                if q
                else ""
            )
            return f"{art.shape('vertices')[0]} vertices, {art.shape('faces')[0]} faces{extra}"
        if stage == "texture":
            t = art.shape("texture")[0]
            return (
                f"{t} x {t} texels, {100 * a.get('seen_share', 0):.1f} % seen, {100 * a.get('filled_share', 0):.1f} % "
                "filled"
            )
    except (KeyError, TypeError, ValueError):
        pass
    return ""


def convergence_svg(report: dict[str, Any], width: int = 560, height: int = 260) -> str:
    """An inline SVG line plot of the solve's total cost (log scale) against the iteration, one
    line per round; markers only (before, after) for a round without a cost history."""
    rounds = report.get("rounds") or []
    series: list[tuple[str, list[float], list[float]]] = []
    offset = 0
    for r in rounds:
        hist = r.get("cost_history")
        if hist:
            ys = [float(c) for c in hist]
            xs = [offset + k for k in range(len(ys))]
        else:
            ci = sum((r.get("costs_initial") or {}).values())
            cf = sum((r.get("costs_final") or {}).values())
            n = int(r.get("iterations") or 1)
            xs, ys = [offset, offset + max(n, 1)], [float(ci), float(cf)]
        series.append((f"round {r.get('round', len(series))}" + ("" if hist else " (before, after)"), xs, ys))
        offset = xs[-1]
    if not series:
        costs = report.get("costs", {}).get("total", {})
        if costs:
            series.append(
                (
                    "total (before, after)",
                    [0, max(int(report.get("iterations") or 1), 1)],
                    [float(costs.get("initial", 0)), float(costs.get("final", 0))],
                )
            )
    pts = [(x, y) for _, xs, ys in series for x, y in zip(xs, ys) if y > 0]
    if not pts:
        return "<p>No cost was recorded.</p>"
    lft, r_, t, b = 70, 20, 20, 40
    x_max = max(max(x for x, _ in pts), 1)
    ly = np.log10([y for _, y in pts])
    y_lo, y_hi = float(np.floor(ly.min())), float(np.ceil(ly.max()))
    if y_hi <= y_lo:
        y_hi = y_lo + 1

    def sx(x: float) -> float:
        return lft + (width - lft - r_) * x / x_max

    def sy(y: float) -> float:
        return t + (height - t - b) * (y_hi - np.log10(max(y, 1e-300))) / (y_hi - y_lo)

    colours = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img" aria-label="solve cost '
        'per iteration">',
        f'<rect x="{lft}" y="{t}" width="{width - lft - r_}" height="{height - t - b}" fill="#fafafa" stroke="#999"/>',
    ]
    for e in range(int(y_lo), int(y_hi) + 1):
        y = sy(10.0**e)
        out.append(
            f'<line x1="{lft}" x2="{width - r_}" y1="{y:.1f}" y2="{y:.1f}" stroke="#ddd"/>'
            f'<text x="{lft - 6}" y="{y + 4:.1f}" font-size="11" text-anchor="end">1e{e}</text>'
        )
    for k in range(0, int(x_max) + 1, max(1, int(np.ceil(x_max / 10)))):
        out.append(f'<text x="{sx(k):.1f}" y="{height - b + 16}" font-size="11" text-anchor="middle">{k}</text>')
    out.append(
        f'<text x="{(lft + width - r_) / 2}" y="{height - 6}" font-size="12" text-anchor="middle">iteration</text>'
    )
    out.append(
        f'<text x="14" y="{(t + height - b) / 2}" font-size="12" text-anchor="middle" transform="rotate(-90 14 '
        f'{(t + height - b) / 2})">cost (1/2 sum rho, px^2)</text>'
    )
    for k, (name, xs, ys) in enumerate(series):
        c = colours[k % len(colours)]
        path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in zip(xs, ys) if y > 0)
        out.append(f'<polyline points="{path}" fill="none" stroke="{c}" stroke-width="2"/>')
        for x, y in zip(xs, ys):
            if y > 0:
                out.append(f'<circle cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="3" fill="{c}"/>')
        out.append(
            f'<text x="{width - r_ - 6}" y="{t + 16 + 14 * k}" font-size="11" text-anchor="end" '
            f'fill="{c}">{html.escape(name)}</text>'
        )
    out.append("</svg>")
    return "".join(out)


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px auto;max-width:1180px;
color:#222;padding:0 16px}
h1{font-size:22px}h2{font-size:18px;border-bottom:1px solid #ccc;padding-bottom:4px;margin-top:32px}
table{border-collapse:collapse;font-size:13px}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f3f3f3}pre{background:#f6f6f6;padding:8px;font-size:12px;overflow:auto;max-height:360px}
figure{display:inline-block;margin:6px;vertical-align:top}figcaption{font-size:12px;color:#555}
img{max-width:100%;height:auto;border:1px solid #eee}.warn{color:#a33}.muted{color:#777}
"""


_SELF_CHECK = """<script>
// once loaded, the page records how many of its images decoded (a broken one shows in red)
window.addEventListener('load', function () {
  var ok = 0, broken = 0;
  document.querySelectorAll('img').forEach(function (im) {
    if (im.complete && im.naturalWidth > 0) { ok++; } else { broken++; im.style.outline = '3px solid red'; }
  });
  document.body.setAttribute('data-images-ok', ok);
  document.body.setAttribute('data-images-broken', broken);
});
</script>"""


def build_report(ws: "Workspace", gt: np.ndarray | None = None) -> tuple[str, dict[str, Any]]:
    """The HTML page of a workspace and a dict of what it holds (sections, images, seconds)."""
    t0 = time.perf_counter()
    arts = {s: ws.current(s) for s in ORDER}
    if not any(arts.values()):
        raise UserError(f"Workspace {ws.url} has no complete stage; run `vggtface run INPUT -w {ws.url}` first.")
    parts: list[str] = [
        f"<h1>vggtface report: {html.escape(str(ws.url))}</h1>",
        f'<p class="muted">written {time.strftime("%Y-%m-%d %H:%M:%S")}; '
        + ", ".join(f'<a href="#{s}">{s}</a>' for s in SECTIONS)
        + "</p>",
    ]
    images = 0

    # configuration
    config = {
        s: {"plugin": a.attrs.get("plugin"), **(a.attrs.get("params") or {})} for s, a in arts.items() if a is not None
    }
    parts.append('<h2 id="config">Configuration</h2><pre>' + html.escape(to_toml(config)) + "</pre>")

    # stages
    rows = []
    warnings: list[tuple[str, str]] = []
    for s, a in arts.items():
        if a is None:
            rows.append(f'<tr><td>{s}</td><td colspan="4" class="muted">not run</td></tr>')
            continue
        secs = a.attrs.get("seconds")
        secs = f"{secs:.2f}" if isinstance(secs, (int, float)) else ""
        rows.append(
            f"<tr><td>{s}</td><td>{html.escape(str(a.attrs.get('plugin')))}</td>"
            f"<td>{html.escape(str(a.attrs.get('plugin_version', '')))}</td>"
            f"<td>{secs}</td><td>{html.escape(stage_summary(s, a))}</td></tr>"
        )
        warnings += [(s, str(w)) for w in (a.attrs.get("warnings") or [])]
        rep = a.attrs.get("report")
        if isinstance(rep, dict):
            warnings += [(s, str(w)) for w in (rep.get("warnings") or []) if (s, str(w)) not in warnings]
    parts.append(
        '<h2 id="stages">Stages</h2><table>'
        "<tr><th>stage</th><th>plugin</th><th>version</th><th>seconds</th><th>summary</th></tr>"
        + "".join(rows)
        + "</table>"
    )
    parts.append(
        '<h2 id="warnings">Warnings</h2>'
        + (
            "<ul>" + "".join(f'<li class="warn"><b>{s}</b>: {html.escape(w)}</li>' for s, w in warnings) + "</ul>"
            if warnings
            else "<p>None.</p>"
        )
    )

    # solve convergence and confidence
    solve, template = arts.get("solve"), arts.get("template")
    parts.append('<h2 id="convergence">Solve convergence</h2>')
    if solve is not None and isinstance(solve.attrs.get("report"), dict):
        rep = solve.attrs["report"]
        parts.append(convergence_svg(rep))
        parts.append(f"<p>{html.escape(str(rep.get('solver')))}: {html.escape(str(rep.get('termination')))}</p>")
    else:
        parts.append("<p>The solve has not run.</p>")
    parts.append('<h2 id="confidence">Per-vertex confidence</h2>')
    if solve is not None and template is not None and "confidence" in solve:
        pts, faces = solve["points"], template["faces"]
        c = solve["confidence"]
        parts.append(
            _img(
                render_values(pts, faces, c, 0.0, 1.0, "confidence", size=280),
                "confidence (1 = many agreeing tracks, 0 = held by the Laplacian only)",
            )
        )
        images += 1
        parts.append(
            f"<p>mean {float(c.mean()):.2f}; {100 * float((c < 0.25).mean()):.1f} % of the vertices below 0.25; "
            f"{int((solve['tracks_used'] == 0).sum())} vertices without a used track.</p>"
        )
        if gt is not None:
            if len(gt) != len(pts):
                raise UserError(
                    f"The ground truth has {len(gt)} vertices but the solve {len(pts)}; pass a mesh with the "
                    "template's vertices."
                )
            err = per_vertex_error_mm(np.asarray(pts, np.float64), np.asarray(gt, np.float64))
            parts.append(
                _img(
                    render_values(pts, faces, err, 0.0, float(np.percentile(err, 99)) or 1.0, "error mm", size=280),
                    f"error against the ground truth (mm; mean {err.mean():.3f}, median {np.median(err):.3f})",
                )
            )
            images += 1
    else:
        parts.append("<p>No confidence in this solve (re-run it with a current solver).</p>")

    # overlays
    parts.append('<h2 id="overlays">Overlays</h2>')
    tracks, frames, geometry, uv = arts.get("tracks"), arts.get("frames"), arts.get("geometry"), arts.get("uv")
    if (
        solve is not None
        and tracks is not None
        and template is not None
        and frames is not None
        and geometry is not None
    ):
        _, h, w = geometry.shape("depth")
        imgs = frames["images"]
        tr, vis, inl = tracks["tracks"], tracks["visible"], solve["inliers"]
        ext, intr, pts, faces = solve["extrinsic"], solve["intrinsic"], solve["points"], template["faces"]
        rejected = (vis & ~inl).sum(1) / np.maximum(vis.sum(1), 1)
        tiles = [
            solve_overlay(
                imgs[i],
                pts,
                faces,
                ext[i],
                intr[i],
                tr[i],
                vis[i],
                inl[i],
                (h, w),
                max_kept=300,
                upscale=1,
                legend=False,
            )
            for i in range(len(ext))
        ]
        parts.append(
            _img(
                contact_sheet(tiles, tile=300),
                "every view: solved mesh (white), kept tracks (green) and rejected ones (red), residual vectors x5 "
                "(yellow, orange)",
                "jpeg",
            )
        )
        worst = int(np.argmax(rejected))
        parts.append(
            _img(
                solve_overlay(
                    imgs[worst], pts, faces, ext[worst], intr[worst], tr[worst], vis[worst], inl[worst], (h, w)
                ),
                f"view {worst}: the most rejected tracks ({100 * rejected[worst]:.0f} %)",
                "jpeg",
                width=700,
            )
        )
        images += 2
        depth = geometry["depth"]
        masks = uv["mask"] >= 0.5 if uv is not None and "mask" in uv else None
        faces_px = []
        for i in range(len(depth)):
            face = np.zeros(depth.shape[1:], bool)
            if masks is not None and i < len(masks):
                m = masks[i]
                rr = np.minimum(np.arange(depth.shape[1]) * m.shape[0] // depth.shape[1], m.shape[0] - 1)
                cc = np.minimum(np.arange(depth.shape[2]) * m.shape[1] // depth.shape[2], m.shape[1] - 1)
                face = m[rr][:, cc]
            faces_px.append(face_depth(depth[i], face, size=240))
        parts.append(
            _img(
                contact_sheet(faces_px, tile=240),
                "depth per view, coloured over the face's range (colour bar per view)",
                "jpeg",
            )
        )
        images += 1
    else:
        parts.append("<p>Overlays need the frames, geometry, tracks and solve stages.</p>")

    # mesh quality
    mesh = arts.get("mesh")
    parts.append('<h2 id="quality">Mesh quality</h2>')
    q = mesh.attrs.get("quality") if mesh is not None else None
    if isinstance(q, dict):
        rows = "".join(
            f"<tr><td>{html.escape(k)}</td>"
            f"<td>{html.escape(json.dumps(v) if not isinstance(v, float) else f'{v:.4g}')}</td></tr>"
            for k, v in q.items()
            if k != "listed"
        )
        parts.append(f"<table>{rows}</table>")
        listed = {k: v for k, v in (q.get("listed") or {}).items() if v}
        if listed:
            parts.append("<p>Faces to look at: " + html.escape(json.dumps(listed)) + "</p>")
    else:
        parts.append("<p>No quality report (mesh.quality=false or an older mesh run).</p>")
    if mesh is not None:
        parts.append(
            "<p>Files: "
            + ", ".join(html.escape(mesh.file_path(n)) for n in mesh.files() if n.startswith("mesh."))
            + "</p>"
        )

    # texture
    tex = arts.get("texture")
    parts.append('<h2 id="texture">Texture</h2>')
    if tex is not None:
        t = tex["texture"]
        small = resize_rgb(t, min(768, t.shape[1]), min(768, t.shape[0]))
        parts.append(
            _img(small, f"texture ({t.shape[1]} x {t.shape[0]}, shown at {small.shape[1]} px)", "jpeg", width=512)
        )
        images += 1
        files = tex.attrs.get("file_bytes") or {}
        parts.append(
            "<p>" + ", ".join(f"{html.escape(tex.file_path(n))} ({b / 1e6:.2f} MB)" for n, b in files.items()) + "</p>"
        )
    else:
        parts.append("<p>The texture stage has not run (<code>vggtface stage run texture -w WS</code>).</p>")

    seconds = time.perf_counter() - t0
    parts.append(f'<p class="muted">report built in {seconds:.2f} s</p>')
    page = (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>vggtface report</title>'
        f"<style>{_CSS}</style></head><body>" + "\n".join(parts) + _SELF_CHECK + "</body></html>"
    )
    return page, {"sections": list(SECTIONS), "images": images, "seconds": seconds, "warnings": len(warnings)}


def write_report(ws: "Workspace", out: str | Path, gt: np.ndarray | None = None) -> dict[str, Any]:
    """Write the page to ``out``; returns the info dict of :func:`build_report` plus ``path`` and ``bytes``."""
    page, info = build_report(ws, gt)
    path = Path(out)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(page, encoding="utf-8")
    except OSError as exc:
        raise UserError(f"Cannot write the report to {path} ({exc.strerror}); pass a writable -o FILE.") from None
    return {**info, "path": str(path), "bytes": path.stat().st_size}
