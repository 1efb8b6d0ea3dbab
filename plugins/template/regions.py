"""Named vertex regions of an open face surface: its boundary loops and k-rings around them.

A face template is a disc with holes: the outer rim, the two eye holes and the mouth hole.
``derive_regions`` finds the loops and names them by size and position (rim = the longest
loop; of the holes, the two closest to each other are the eyes, the remaining one the
mouth; left/right from the surface's facing direction and the mouth-to-eyes "up"), then grows
each by ``rings`` edge rings. ``json_regions`` reads the reference's index lists (JSON, never a
pickle) and maps them to the same names.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vggtface.errors import UserError
from vggtface.geometry import half_edges, k_ring

from .subdivide import lift_region


def boundary_loops(faces: np.ndarray, n_vertices: int) -> list[np.ndarray]:
    """Ordered vertex loops [int32] of the mesh boundary (edges used by one face only).

    Raises ValueError when a boundary vertex has more than one outgoing boundary edge
    (a non-manifold "bow-tie" vertex).
    """
    half = half_edges(faces)
    key = half[:, 0] * n_vertices + half[:, 1]
    rev = half[:, 1] * n_vertices + half[:, 0]
    border = half[~np.isin(key, rev)]
    if len(border) == 0:
        return []
    if len(np.unique(border[:, 0])) != len(border):
        raise ValueError("the mesh boundary is not manifold (a vertex starts two boundary edges)")
    nxt = np.full(n_vertices, -1, dtype=np.int64)
    nxt[border[:, 0]] = border[:, 1]
    todo = np.zeros(n_vertices, dtype=bool)
    todo[border[:, 0]] = True
    loops: list[np.ndarray] = []
    for start in border[:, 0]:
        if not todo[start]:
            continue
        loop = [int(start)]
        todo[start] = False
        cur = int(nxt[start])
        while cur != start:
            if cur < 0 or not todo[cur]:
                raise ValueError("the mesh boundary does not close into loops")
            loop.append(cur)
            todo[cur] = False
            cur = int(nxt[cur])
        loops.append(np.asarray(loop, dtype=np.int32))
    return loops


def _perimeter(vertices: np.ndarray, loop: np.ndarray) -> float:
    p = vertices[loop]
    return float(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1).sum())


def facing_direction(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit area-weighted mean normal (the side the counter-clockwise faces look at)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]).sum(axis=0)
    return n / max(np.linalg.norm(n), 1e-30)


def classify_loops(vertices: np.ndarray, faces: np.ndarray, loops: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Name boundary loops: ``boundary`` (rim), ``left_eye``/``right_eye`` (or ``eye_0``/``eye_1``
    when there is no mouth to tell up from down), ``mouth``; extra small holes ``hole_<i>``."""
    v = np.asarray(vertices, dtype=np.float64)
    if not loops:
        return {}
    order = sorted(range(len(loops)), key=lambda i: -_perimeter(v, loops[i]))
    named: dict[str, np.ndarray] = {"boundary": loops[order[0]]}
    holes = [loops[i] for i in order[1:]]
    main, extra = holes[:3], holes[3:]
    for i, h in enumerate(extra):
        named[f"hole_{i}"] = h
    centres = [v[h].mean(axis=0) for h in main]
    eyes: list[np.ndarray] = []
    mouth = None
    if len(main) == 1:
        mouth = main[0]
    elif len(main) == 2:
        eyes = main
    elif len(main) == 3:
        pairs = [(0, 1), (0, 2), (1, 2)]
        a, b = min(pairs, key=lambda p: np.linalg.norm(centres[p[0]] - centres[p[1]]))
        eyes = [main[a], main[b]]
        mouth = main[3 - a - b]
    if mouth is not None:
        named["mouth"] = mouth
    if len(eyes) == 2:
        if mouth is not None:
            front = facing_direction(v, faces)
            up = 0.5 * (v[eyes[0]].mean(0) + v[eyes[1]].mean(0)) - v[mouth].mean(0)
            left = np.cross(up, front)
            d0, d1 = (float(v[e].mean(0) @ left) for e in eyes)
            named["left_eye"], named["right_eye"] = (eyes[0], eyes[1]) if d0 >= d1 else (eyes[1], eyes[0])
        else:
            named["eye_0"], named["eye_1"] = eyes
    return named


def _finish(regions: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Add the canonical names the pipeline reads: mouth_interior, eyes, boundary."""
    out = {k: np.unique(np.asarray(v, dtype=np.int32)) for k, v in regions.items()}
    if "mouth_interior" not in out and "mouth" in out:
        out["mouth_interior"] = out["mouth"]
    if "boundary" not in out and "face_boundary" in out:
        out["boundary"] = out["face_boundary"]
    eye_parts = [out[k] for k in ("left_eye", "right_eye", "eye_0", "eye_1") if k in out]
    if "eyes" not in out and eye_parts:
        out["eyes"] = np.unique(np.concatenate(eye_parts)).astype(np.int32)
    return out


def derive_regions(
    vertices: np.ndarray, faces: np.ndarray, rings: int = 0, ring_scale: int = 1
) -> dict[str, np.ndarray]:
    """Regions from the surface itself: each named boundary loop grown by ``rings * ring_scale``
    rings, plus ``mouth_inner`` / ``mouth_inner_inner`` (the mouth loop grown by one and two more
    base rings, as in the reference's lists) and the canonical ``mouth_interior``, ``eyes``,
    ``boundary``.

    ``ring_scale`` is 2**subdivision when the mesh was subdivided, so that ring counts refer to
    the base mesh (one base ring is two rings after a midpoint pass).
    """
    n = len(vertices)
    loops = classify_loops(vertices, faces, boundary_loops(faces, n))
    k = rings * ring_scale
    out = {name: k_ring(faces, loop, k, n) for name, loop in loops.items()}
    if "mouth" in loops:
        out["mouth_inner"] = k_ring(faces, loops["mouth"], k + ring_scale, n)
        out["mouth_inner_inner"] = k_ring(faces, loops["mouth"], k + 2 * ring_scale, n)
    return _finish(out)


def json_regions(
    path: str | Path, n_base: int, subdivision_edges: list[np.ndarray]
) -> dict[str, np.ndarray]:
    """Regions from a JSON object of name -> vertex index list (flame_face_regions.json).

    Names lose a trailing ``_indices``. Lists ending in ``_refine`` index the once-subdivided
    mesh and replace their coarse list when exactly one subdivision pass was made; otherwise
    coarse lists are lifted through each pass (:func:`lift_region`). ``n_base`` is the vertex
    count before subdivision.
    """
    p = Path(path)
    if p.suffix.lower() in (".pkl", ".pickle"):
        raise UserError(
            f"Template regions file {p} is a pickle, which vggtface never loads; convert it to a JSON object of name "
            "-> index list."
        )
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(
            f"Template regions file {p} could not be read as JSON ({exc}); pass a JSON object of name -> index list."
        ) from None
    if not isinstance(data, dict):
        raise UserError(f"Template regions file {p} must hold a JSON object of name -> vertex index list.")
    coarse: dict[str, np.ndarray] = {}
    refined: dict[str, np.ndarray] = {}
    for key, val in data.items():
        name = str(key)
        is_refine = name.endswith("_refine")
        if is_refine:
            name = name[: -len("_refine")]
        if name.endswith("_indices"):
            name = name[: -len("_indices")]
        try:
            idx = np.asarray(val, dtype=np.int64).reshape(-1)
        except (TypeError, ValueError):
            raise UserError(f"Template regions file {p}: '{key}' is not a list of vertex indices.") from None
        (refined if is_refine else coarse)[name] = idx
    n_final = n_base + sum(len(e) for e in subdivision_edges)
    out: dict[str, np.ndarray] = {}
    for name, idx in coarse.items():
        if idx.size and (idx.min() < 0 or idx.max() >= n_base):
            raise UserError(
                f"Template regions file {p}: '{name}' has indices outside the template's {n_base} vertices."
            )
        n = n_base
        for edges in subdivision_edges:
            idx = lift_region(idx, edges, n)
            n += len(edges)
        out[name] = idx
    if len(subdivision_edges) == 1:
        for name, idx in refined.items():
            if idx.size and (idx.min() < 0 or idx.max() >= n_final):
                raise UserError(
                    f"Template regions file {p}: '{name}_refine' has indices outside the subdivided template's "
                    f"{n_final} vertices."
                )
            out[name] = idx
    return _finish(out)
