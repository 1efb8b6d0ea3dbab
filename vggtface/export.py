"""PNG views and PLY point clouds of a workspace's artifacts (``vggtface inspect WS --export DIR``).

Layout written under ``out_dir`` (``XX`` = view index, zero padded)::

    frames/view_XX.png, frames/sheet.png          the square crops, and all views on one sheet
    geometry/depth_XX.png, depth_sheet.png        depth colour-mapped (viridis-like, near = dark,
                                                  far = yellow; zero / non-finite depth black)
    geometry/depth_face_XX.png, depth_face_sheet.png   depth coloured over the face's range (the uv
                                                  mask, 1st-99th percentile), the rest dimmed,
                                                  with a colour bar in the depth's units
    geometry/depth_conf_XX.png, depth_conf_sheet.png
    geometry/points_XX.ply                        per-view point map coloured by the image,
                                                  pixels with depth_conf in the top
                                                  ``1 - conf_quantile`` of that view
    geometry/cameras.ply                          camera centres
    uv/uv_XX.png, uv/uv_sheet.png                 UV colour-coded: red = u, green = v (0..1 ->
                                                  0..255), pixels with mask < 0.5 dimmed
    uv/mask_XX.png, uv/mask_sheet.png             mask as grey (0..1 -> 0..255)
    tracks/overlay_XX.png, overlay_sheet.png      visible tracks as dots coloured by the vertex
                                                  UV on the frame resized to the backbone size
    tracks/points.ply                             3D candidates of all visible tracks
    fusion/points.ply, solve/points.ply           per-vertex points coloured by UV (unseen /
                                                  track-less vertices grey)
    solve/cameras.ply                             refined camera centres
    solve/overlay_XX.png, overlay_sheet.png       each frame with the solved mesh's wireframe, the
                                                  kept (green) and rejected (red) tracks and their
                                                  residual vectors x5, with a legend
    solve/confidence.png                          the solved mesh from three angles coloured by the
                                                  per-vertex confidence, with a colour bar
    solve/error_mm.png                            the same coloured by the error against ``gt``
                                                  (mm), when a ground truth is given
    mesh/quality.json                             the mesh stage's quality report
    texture/views.png                             views blended per texel (0 = filled)
    template/template.ply                         the template mesh coloured by UV
    <stage>/files/...                             copies of the files stored beside the arrays
                                                  (mesh.ply, mesh.obj, cameras/ of the mesh stage)

Pixel convention as everywhere in vggtface: x right, y down, pixel centres at +0.5, so the
track (x, y) lies in pixel column ``floor(x)``, row ``floor(y)``. Everything is vectorised
numpy; PNGs are written with Pillow, PLYs with a small binary little-endian writer.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from vggtface.errors import UserError
from vggtface.evaluation import per_vertex_error_mm
from vggtface.geometry import camera_centers
from vggtface.imaging import colormap, resize_rgb
from vggtface.inspection import check_stages, input_fingerprints
from vggtface.overlays import face_depth, render_values, solve_overlay
from vggtface.plyio import ply_bytes

if TYPE_CHECKING:  # pragma: no cover
    from vggtface.artifacts import Artifact, Workspace

UNSEEN_GREY = 128
SHEET_TILE = 256


# -- colour helpers ---------------------------------------------------------------------------


def robust_range(
    values: np.ndarray, valid: np.ndarray, lo_pct: float = 1.0, hi_pct: float = 99.0
) -> tuple[float, float]:
    """Percentile range of ``values[valid]`` (a sample of at most ~1M values); (0, 1) if empty."""
    v = np.asarray(values)[np.asarray(valid, dtype=bool)]
    if v.size == 0:
        return 0.0, 1.0
    if v.size > 1_000_000:
        v = v[:: v.size // 1_000_000]
    lo, hi = np.percentile(v.astype(np.float64), [lo_pct, hi_pct])
    if not hi > lo:
        lo, hi = float(v.min()), float(v.max())
    if not hi > lo:
        hi = lo + 1.0
    return float(lo), float(hi)


def colorize(values: np.ndarray, valid: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Colour-map ``values`` linearly from ``lo`` (dark purple) to ``hi`` (yellow); invalid black."""
    rgb = colormap((np.asarray(values, dtype=np.float64) - lo) / (hi - lo))
    rgb[~np.asarray(valid, dtype=bool)] = 0
    return rgb


def uv_colors(uv: np.ndarray) -> np.ndarray:
    """UV in [0,1] to u8 RGB [...,3]: red = u, green = v, blue = 0 (outside [0,1] clipped)."""
    uv = np.nan_to_num(np.clip(np.asarray(uv, dtype=np.float64), 0.0, 1.0), nan=0.0)
    out = np.zeros(uv.shape[:-1] + (3,), dtype=np.uint8)
    out[..., :2] = np.rint(uv * 255.0).astype(np.uint8)
    return out


def uv_image(uv: np.ndarray, mask: np.ndarray | None, threshold: float = 0.5, dim: float = 0.25) -> np.ndarray:
    """Colour-coded UV image [hu,wu,3]; pixels with ``mask < threshold`` scaled by ``dim``."""
    rgb = uv_colors(uv)
    if mask is not None:
        off = np.asarray(mask) < threshold
        rgb[off] = np.rint(rgb[off] * dim).astype(np.uint8)
    return rgb


def grey_image(values: np.ndarray) -> np.ndarray:
    """Values in [0,1] to a u8 grey RGB image (clipped)."""
    g = np.rint(np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=-1)


def disk_offsets(radius: float) -> np.ndarray:
    """Integer (dy, dx) offsets [K,2] of the pixels within ``radius`` of a pixel centre."""
    r = int(np.floor(radius))
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    keep = dy**2 + dx**2 <= radius**2 + 1e-9
    return np.stack([dy[keep], dx[keep]], axis=1)


def draw_dots(image: np.ndarray, xy: np.ndarray, colors: np.ndarray, radius: float = 1.5) -> np.ndarray:
    """Copy of ``image`` [H,W,3] u8 with a filled disk of ``colors[i]`` around each ``xy[i]``.

    ``xy`` are pixel coordinates (x right, y down, centres at +0.5): the disk centre is pixel
    (row floor(y), col floor(x)). Where dots overlap one of them shows; off-image parts are clipped.
    """
    out = np.array(image, dtype=np.uint8, copy=True)
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if xy.shape[0] == 0:
        return out
    ok = np.all(np.isfinite(xy), axis=1)
    xy, colors = xy[ok], np.asarray(colors, dtype=np.uint8).reshape(-1, 3)[ok]
    col = np.floor(xy[:, 0]).astype(np.int64)
    row = np.floor(xy[:, 1]).astype(np.int64)
    off = disk_offsets(radius)
    rr = (row[:, None] + off[None, :, 0]).ravel()
    cc = (col[:, None] + off[None, :, 1]).ravel()
    cols = np.repeat(colors, len(off), axis=0)
    inside = (rr >= 0) & (rr < out.shape[0]) & (cc >= 0) & (cc < out.shape[1])
    out[rr[inside], cc[inside]] = cols[inside]
    return out


def contact_sheet(tiles: Sequence[np.ndarray], tile: int = SHEET_TILE, cols: int | None = None) -> np.ndarray:
    """All ``tiles`` (u8 RGB) on one grid image, row by row, each scaled to ``tile`` px wide
    (never enlarged) and labelled with its index in the top-left corner."""
    from PIL import Image, ImageDraw

    n = len(tiles)
    if n == 0:
        return np.zeros((1, 1, 3), np.uint8)
    cols = cols or int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    w0 = min(tile, max(t.shape[1] for t in tiles))
    scaled = [resize_rgb(t, w0, max(1, round(t.shape[0] * w0 / t.shape[1]))) for t in tiles]
    h0 = max(t.shape[0] for t in scaled)
    gap = 2
    sheet = np.zeros((rows * h0 + (rows - 1) * gap, cols * w0 + (cols - 1) * gap, 3), np.uint8)
    for i, t in enumerate(scaled):
        r, c = divmod(i, cols)
        y, x = r * (h0 + gap), c * (w0 + gap)
        sheet[y : y + t.shape[0], x : x + t.shape[1]] = t
    img = Image.fromarray(sheet)
    draw = ImageDraw.Draw(img)
    for i in range(n):
        r, c = divmod(i, cols)
        y, x = r * (h0 + gap), c * (w0 + gap)
        label = str(i)
        box = draw.textbbox((x + 3, y + 2), label)
        draw.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=(0, 0, 0))
        draw.text((x + 3, y + 2), label, fill=(255, 255, 255))
    return np.asarray(img)


# -- writers ----------------------------------------------------------------------------------


def write_png(path: Path, image: np.ndarray) -> Path:
    """Write a u8 RGB (or grey) image as PNG; returns ``path``."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(path, compress_level=3)
    return path


def write_ply(
    path: Path, points: np.ndarray, colors: np.ndarray | None = None, faces: np.ndarray | None = None
) -> Path:
    """Binary PLY of points (optional u8 colours, optional triangles) at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(ply_bytes(points, faces, colors=colors, comment="written by vggtface"))
    return path


# -- per-stage exporters ----------------------------------------------------------------------


class _Context:
    def __init__(
        self, ws: "Workspace", out: Path, conf_quantile: float, dot_radius: float, gt: np.ndarray | None = None
    ):
        self.gt = gt
        self.ws = ws
        self.out = out
        self.conf_quantile = conf_quantile
        self.dot_radius = dot_radius
        self.written: list[Path] = []

    def png(self, rel: str, image: np.ndarray) -> None:
        self.written.append(write_png(self.out / rel, image))

    def ply(
        self, rel: str, points: np.ndarray, colors: np.ndarray | None = None, faces: np.ndarray | None = None
    ) -> None:
        if len(points) == 0:
            return
        self.written.append(write_ply(self.out / rel, points, colors, faces))

    def series(self, stage: str, stem: str, images: Sequence[np.ndarray]) -> None:
        digits = max(2, len(str(len(images) - 1)))
        for i, img in enumerate(images):
            self.png(f"{stage}/{stem}_{i:0{digits}d}.png", img)
        if images:
            self.png(f"{stage}/{stem}_sheet.png" if stem != "view" else f"{stage}/sheet.png", contact_sheet(images))

    def upstream(self, art: "Artifact", stage: str) -> "Artifact | None":
        """The ``stage`` artifact ``art`` was computed from (its recorded input), else the current one."""
        fp = input_fingerprints(art.attrs.get("inputs", {})).get(stage)
        if fp and self.ws.is_complete(stage, fp):
            return self.ws.open(stage, fp)
        return self.ws.current(stage)

    def frames_for(self, art: "Artifact") -> "Artifact | None":
        """The frames behind ``art`` (through its geometry / uv inputs when not direct)."""
        seen: set[str] = set()
        todo = [art]
        while todo:
            a = todo.pop(0)
            if a.stage == "frames":
                return a
            if a.stage in seen:
                continue
            seen.add(a.stage)
            for s in ("frames", "geometry", "uv"):
                if s in input_fingerprints(a.attrs.get("inputs", {})):
                    up = self.upstream(a, s)
                    if up is not None:
                        todo.append(up)
        return self.ws.current("frames")

    def vertex_uvs(self, art: "Artifact") -> np.ndarray | None:
        """Per-vertex template UVs [N,2] for a tracks / fusion / solve artifact: those of the
        template it was computed from (each of these stages declares the template an input)."""
        template = self.upstream(art, "template")
        return template["uvs"] if template is not None else None


def _vertex_colors(uvs: np.ndarray | None, n: int, seen: np.ndarray | None = None) -> np.ndarray:
    colors = uv_colors(uvs) if uvs is not None and len(uvs) == n else np.full((n, 3), 200, np.uint8)
    if seen is not None:
        colors[~np.asarray(seen, dtype=bool)] = UNSEEN_GREY
    return colors


def _camera_colors(v: int) -> np.ndarray:
    return colormap(np.linspace(0.0, 1.0, v) if v > 1 else np.zeros(1))


def _export_frames(ctx: _Context, art: "Artifact") -> None:
    images = art["images"]
    ctx.series("frames", "view", list(images))


def _export_geometry(ctx: _Context, art: "Artifact") -> None:
    depth = art["depth"]
    valid = np.isfinite(depth) & (depth > 0)
    lo, hi = robust_range(depth, valid)
    ctx.series("geometry", "depth", [colorize(d, m, lo, hi) for d, m in zip(depth, valid)])

    uv = ctx.ws.current("uv")
    faces_px = []
    for i in range(len(depth)):
        face = np.zeros(depth.shape[1:], bool)
        if uv is not None and "mask" in uv and i < uv.shape("mask")[0]:
            m = np.asarray(uv.array("mask")[i]) >= 0.5
            rows = (np.arange(depth.shape[1]) * m.shape[0] // depth.shape[1]).clip(0, m.shape[0] - 1)
            cols = (np.arange(depth.shape[2]) * m.shape[1] // depth.shape[2]).clip(0, m.shape[1] - 1)
            face = m[rows][:, cols]
        faces_px.append(face_depth(depth[i], face))
    ctx.series("geometry", "depth_face", faces_px)

    conf = art["depth_conf"] if "depth_conf" in art else None
    if conf is not None:
        cvalid = np.isfinite(conf)
        clo, chi = robust_range(conf, cvalid)
        ctx.series("geometry", "depth_conf", [colorize(c, m, clo, chi) for c, m in zip(conf, cvalid)])

    if "points" in art:
        points = art["points"]
        v, h, w = depth.shape
        frames = ctx.frames_for(art)
        images = frames["images"] if frames is not None else None
        digits = max(2, len(str(v - 1)))
        for i in range(v):
            keep = valid[i] & np.all(np.isfinite(points[i]), axis=-1)
            if conf is not None and 0.0 < ctx.conf_quantile < 1.0 and keep.any():
                keep &= conf[i] >= np.quantile(conf[i][keep], ctx.conf_quantile)
            if images is not None and i < len(images):
                rgb = resize_rgb(images[i], w, h)
            else:
                rgb = colorize(depth[i], valid[i], lo, hi)
            ctx.ply(f"geometry/points_{i:0{digits}d}.ply", points[i][keep], rgb[keep])
    if "extrinsic" in art:
        ext = art["extrinsic"]
        ctx.ply("geometry/cameras.ply", camera_centers(ext), _camera_colors(len(ext)))


def _export_uv(ctx: _Context, art: "Artifact") -> None:
    uv = art["uv"]
    mask = art["mask"] if "mask" in art else None
    masks = list(mask) if mask is not None else [None] * len(uv)
    ctx.series("uv", "uv", [uv_image(u, m) for u, m in zip(uv, masks)])
    if mask is not None:
        ctx.series("uv", "mask", [grey_image(m) for m in mask])
    if "occluder" in art:
        ctx.series("uv", "occluder", [grey_image(m) for m in art["occluder"]])


def _backbone_size(ctx: _Context, art: "Artifact") -> tuple[int, int]:
    geometry = ctx.upstream(art, "geometry")
    if geometry is not None and "depth" in geometry:
        _, h, w = geometry.shape("depth")
        return int(h), int(w)
    return 518, 518


def _export_tracks(ctx: _Context, art: "Artifact") -> None:
    tracks, visible = art["tracks"], art["visible"]
    v, n = visible.shape
    colors = _vertex_colors(ctx.vertex_uvs(art), n)
    h, w = _backbone_size(ctx, art)
    frames = ctx.frames_for(art)
    images = frames["images"] if frames is not None else None
    overlays = []
    for i in range(v):
        base = resize_rgb(images[i], w, h) if images is not None and i < len(images) else np.zeros((h, w, 3), np.uint8)
        vis = visible[i]
        overlays.append(draw_dots(base, tracks[i][vis], colors[vis], ctx.dot_radius))
    ctx.series("tracks", "overlay", overlays)
    if "points" in art:
        pts = art["points"]
        ctx.ply("tracks/points.ply", pts[visible], np.broadcast_to(colors, (v, n, 3))[visible])


def _export_points(stage: str) -> Callable[[_Context, "Artifact"], None]:
    def run(ctx: _Context, art: "Artifact") -> None:
        pts = art["points"]
        if "seen" in art:
            seen = art["seen"]
        elif "inliers" in art:
            seen = art["inliers"].any(axis=0)
        else:
            seen = None
        ctx.ply(f"{stage}/points.ply", pts, _vertex_colors(ctx.vertex_uvs(art), len(pts), seen))
        if "extrinsic" in art:
            ext = art["extrinsic"]
            ctx.ply(f"{stage}/cameras.ply", camera_centers(ext), _camera_colors(len(ext)))

    return run


def _export_solve(ctx: _Context, art: "Artifact") -> None:

    _export_points("solve")(ctx, art)
    template = ctx.upstream(art, "template")
    tracks_art = ctx.upstream(art, "tracks")
    if template is None or "faces" not in template:
        return
    pts, faces = art["points"], template["faces"]
    ext, intr = art["extrinsic"], art["intrinsic"]
    if tracks_art is not None and "inliers" in art:
        tracks, visible, inliers = tracks_art["tracks"], tracks_art["visible"], art["inliers"]
        h, w = _backbone_size(ctx, art)
        frames = ctx.frames_for(art)
        images = frames["images"] if frames is not None else None
        overlays = []
        for i in range(len(ext)):
            base = images[i] if images is not None and i < len(images) else np.zeros((h, w, 3), np.uint8)
            overlays.append(solve_overlay(base, pts, faces, ext[i], intr[i], tracks[i], visible[i], inliers[i], (h, w)))
        ctx.series("solve", "overlay", overlays)
    if "confidence" in art:
        ctx.png("solve/confidence.png", render_values(pts, faces, art["confidence"], 0.0, 1.0, "confidence"))
    if ctx.gt is not None:
        gt = np.asarray(ctx.gt, np.float64)
        if len(gt) != len(pts):
            raise UserError(
                f"The ground truth has {len(gt)} vertices but the solve {len(pts)}; pass a mesh with the template's "
                "vertices (e.g. ground_truth.ply of `vggtface synth`)."
            )
        err = per_vertex_error_mm(np.asarray(pts, np.float64), gt)
        hi = float(np.percentile(err, 99)) or 1.0
        ctx.png("solve/error_mm.png", render_values(pts, faces, err, 0.0, hi, "error mm"))


def _export_texture(ctx: _Context, art: "Artifact") -> None:
    if "views" in art:
        views = art["views"]
        top = max(int(views.max()), 1)
        ctx.png("texture/views.png", colormap(views / top))


def _export_template(ctx: _Context, art: "Artifact") -> None:
    verts = art["vertices"]
    uvs = art["uvs"] if "uvs" in art else None
    faces = art["faces"] if "faces" in art else None
    ctx.ply("template/template.ply", verts, _vertex_colors(uvs, len(verts)), faces)


def _export_mesh(ctx: _Context, art: "Artifact") -> None:
    import json

    if isinstance(art.attrs.get("quality"), dict):
        path = ctx.out / "mesh" / "quality.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(art.attrs["quality"], indent=1) + "\n")
        ctx.written.append(path)
    if "mesh.ply" not in art.files() and "vertices" in art:
        faces = art["faces"] if "faces" in art else None
        uvs = art["uvs"] if "uvs" in art else None
        ctx.ply("mesh/mesh.ply", art["vertices"], _vertex_colors(uvs, len(art["vertices"])), faces)


_EXPORTERS: dict[str, Callable[[_Context, "Artifact"], None]] = {
    "template": _export_template,
    "frames": _export_frames,
    "geometry": _export_geometry,
    "uv": _export_uv,
    "tracks": _export_tracks,
    "fusion": _export_points("fusion"),
    "solve": _export_solve,
    "mesh": _export_mesh,
    "texture": _export_texture,
}


def _copy_files(ctx: _Context, art: "Artifact") -> None:
    for rel in art.files():
        target = ctx.out / art.stage / "files" / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(art.read_file(rel))
        ctx.written.append(target)


def export(
    workspace: "Workspace",
    out_dir: str | Path,
    stages: list[str] | None = None,
    conf_quantile: float = 0.5,
    dot_radius: float = 1.5,
    gt: np.ndarray | None = None,
) -> list[Path]:
    """Write PNG views and PLY point clouds of the current artifacts under ``out_dir``.

    stages: the stages to export (default: all); stages that were not run are skipped.
    conf_quantile: geometry point clouds keep, per view, the pixels whose depth_conf is at
        least this quantile of the view's valid pixels (0 keeps all valid pixels).
    dot_radius: radius in pixels of the track dots on the overlays.
    gt: ground-truth vertices [N,3] (the template's vertices, metres) for solve/error_mm.png.
    Returns the paths written, in the order written. Raises :class:`UserError` for an unknown
    stage or a workspace that does not exist.
    """
    names = check_stages(stages)
    if not workspace.exists():
        raise UserError(f"Workspace {workspace.url} does not exist; run `vggtface run INPUT -w {workspace.url}` first.")
    if not 0.0 <= conf_quantile < 1.0:
        raise UserError(f"conf_quantile={conf_quantile} is outside [0, 1); pass a quantile such as 0.5.")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(
            f"Cannot create the export folder {out} ({exc.strerror}); pass a writable --export DIR."
        ) from None
    ctx = _Context(workspace, out, conf_quantile, dot_radius, gt)
    for stage in names:
        art = workspace.current(stage)
        if art is None:
            continue
        _EXPORTERS[stage](ctx, art)
        _copy_files(ctx, art)
    return ctx.written
