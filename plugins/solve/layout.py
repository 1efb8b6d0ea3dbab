"""The vertices' layout along the surface, shrunk towards the template's where two kinds of evidence agree it slid.

An error of the UV network that every view shares gives every track of a vertex the same wrong
surface point: the views agree, the surface is right and the vertex has slid along it. With p the
refined points, A the template similarity-aligned to them over the seen vertices (Umeyama), n_j
the points' vertex normals, the offset o_j = p_j - A_j splits into a part along the normal,
(o_j . n_j) n_j, and a tangential part t_j. Two estimates of the share of t that is slide:

- the shape's: a person's own shape moves the template's vertices at most about KAPPA times as
  far along the surface as across it, and the slide adds to the tangential part alone, so with
  N^2 = mean_j (o_j . n_j)^2 and T^2 = mean_j |t_j|^2 over the seen vertices the Wiener gain of a
  slide uncorrelated with the shape is  a_shape = 1 - KAPPA^2 N^2 / T^2;
- the eyes': the eye holes' slide s_j (eye_holes.py) is the slide the masks measure at the seen
  eye-rim vertices R, where the tangential offset before it was t_j, so
  a_eyes = mean_R |s_j|^2 / mean_R |t_j|^2.

Every vertex moves by -a t_j with a = clip(min(a_shape, a_eyes), 0, MAX_SHRINK), one gain for the
face: a person whose shape moves the template along the surface more than KAPPA allows slides
nothing at the eyes, and a slide at the eyes alone is not a slide of the face. Without the eye
holes' evidence (no masks, no eye regions, a slide left out) a is 0.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import vertex_normals

from .laplacian import aligned_template

KAPPA = 1.6
"""The tangential-to-normal ratio of the RMS offsets a person's shape gives from the template, at most."""
MAX_SHRINK = 0.4
"""The largest share of the tangential offset taken back: the template's layout is a prior, not the answer."""


def tangential_offsets(
    points: np.ndarray, faces: np.ndarray, template: np.ndarray, seen: np.ndarray
) -> tuple[np.ndarray, float, float]:
    """(t [N,3], N^2, T^2) of the module doc: the tangential offsets of ``points`` [N,3] from ``template``
    [N,3] aligned to them over ``seen`` bool [N], and the mean squared normal and tangential offsets
    over ``seen`` (the points' units squared)."""
    p = np.asarray(points, dtype=np.float64)
    offset = p - aligned_template(np.asarray(template, dtype=np.float64), p, seen)
    normals = vertex_normals(p, faces)
    along = np.einsum("ij,ij->i", offset, normals)
    tangential = offset - along[:, None] * normals
    return tangential, float(np.mean(along[seen] ** 2)), float(np.mean(np.sum(tangential[seen] ** 2, axis=1)))


def shape_gain(normal_ms: float, tangential_ms: float, kappa: float = KAPPA) -> float:
    """a_shape of the module doc, clipped to [0, 1], from the mean squared normal and tangential offsets
    (0 where either is not finite or there is no tangential offset)."""
    if not (np.isfinite(normal_ms) and np.isfinite(tangential_ms)) or tangential_ms <= 0.0:
        return 0.0
    return float(np.clip(1.0 - kappa**2 * normal_ms / tangential_ms, 0.0, 1.0))


def eye_gain(slide: np.ndarray, tangential: np.ndarray) -> float:
    """a_eyes of the module doc, clipped to [0, 1], from the eye holes' slide [R,3] and the tangential offsets
    before it [R,3] at the seen eye-rim vertices (0 where there are none or nothing is finite)."""
    if not len(slide):
        return 0.0
    moved, offset = float(np.mean(np.sum(slide**2, axis=1))), float(np.mean(np.sum(tangential**2, axis=1)))
    if not (np.isfinite(moved) and np.isfinite(offset)) or offset <= 0.0:
        return 0.0
    return float(np.clip(moved / offset, 0.0, 1.0))


def shrink_layout(
    points: np.ndarray, faces: np.ndarray, template: np.ndarray, seen: np.ndarray, eyes: float
) -> tuple[np.ndarray, dict]:
    """(points [N,3] moved by -a t_j, the report entry: ``ratio`` T / N, ``shape_gain``, ``eye_gain`` and
    ``gain`` a) (module doc); ``seen`` bool [N]: the vertices with a used track (at least 3 of them, else
    nothing moves); ``eyes``: a_eyes (:func:`eye_gain`; 0 without the eye holes' evidence)."""
    p = np.asarray(points, dtype=np.float64)
    seen = np.asarray(seen, bool)
    if seen.sum() < 3:
        return p, {"ratio": None, "shape_gain": 0.0, "eye_gain": round(eyes, 4), "gain": 0.0}
    tangential, normal_ms, tangential_ms = tangential_offsets(p, faces, template, seen)
    shape = shape_gain(normal_ms, tangential_ms)
    gain = float(np.clip(min(shape, eyes), 0.0, MAX_SHRINK))
    ratio = float(np.sqrt(tangential_ms / normal_ms)) if normal_ms > 0 else float("inf")
    entry = {
        "ratio": round(ratio, 4) if np.isfinite(ratio) else None,
        "shape_gain": round(shape, 4),
        "eye_gain": round(eyes, 4),
        "gain": round(gain, 4),
    }
    return (p - gain * tangential if gain > 0 else p), entry
