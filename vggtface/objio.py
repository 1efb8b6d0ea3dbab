"""Wavefront OBJ text with per-vertex UVs (``vt`` lines sharing the vertex indices) and its
minimal MTL material; plain numpy, bytes out. The PLY writer is :mod:`vggtface.plyio`."""

from __future__ import annotations

import numpy as np


def obj_bytes(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray | None = None, mtl: str | None = None) -> bytes:
    """Wavefront OBJ text; with UVs each face corner is ``i/i`` (vertex and vt share the index).

    UVs are written as stored (the template's layout); OBJ readers take v=0 at the bottom.
    """
    out = [f"# vggtface mesh: {len(vertices)} vertices, {len(faces)} faces\n"]
    if mtl:
        out.append(f"mtllib {mtl}\nusemtl face\n")
    out.append(_lines("v %.7g %.7g %.7g\n", np.asarray(vertices, dtype=np.float64)))
    f1 = np.asarray(faces, dtype=np.int64) + 1
    if uvs is not None:
        out.append(_lines("vt %.7g %.7g\n", np.asarray(uvs, dtype=np.float64)))
        out.append(_lines("f %d/%d %d/%d %d/%d\n", np.repeat(f1, 2, axis=1)))
    else:
        out.append(_lines("f %d %d %d\n", f1))
    return "".join(out).encode("ascii")


def _lines(row_format: str, rows: np.ndarray) -> str:
    """``row_format`` applied to every row, as ``np.savetxt`` writes it, in one formatting call."""
    return (row_format * len(rows)) % tuple(rows.ravel().tolist())


def mtl_bytes(texture: str | None = None) -> bytes:
    """A minimal material (grey; ``map_Kd`` when a texture image name is given)."""
    lines = ["newmtl face", "Ka 1 1 1", "Kd 0.8 0.8 0.8", "Ks 0 0 0", "d 1", "illum 1"]
    if texture:
        lines.append(f"map_Kd {texture}")
    return ("\n".join(lines) + "\n").encode("ascii")
