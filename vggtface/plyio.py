"""Binary little-endian PLY bytes: float x, y, z, optional per-vertex UV (s, t) and colour
(uchar red, green, blue), optional triangles (uchar-count int lists). Plain numpy, used
instead of trimesh's PLY export (smaller files, written faster: the benchmark notes); trimesh
reads these files back (tests/test_export.py)."""

from __future__ import annotations

import numpy as np


def ply_bytes(
    vertices: np.ndarray,
    faces: np.ndarray | None = None,
    *,
    uvs: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    comment: str = "vggtface",
) -> bytes:
    """The PLY file of ``vertices`` [N,3] (with ``uvs`` [N,2], ``colors`` [N,3] u8, ``faces`` [F,3])."""
    v = np.asarray(vertices, dtype="<f4").reshape(-1, 3)
    fields: list[tuple] = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", f"comment {comment}", f"element vertex {len(v)}"]
    header += [f"property float {a}" for a in "xyz"]
    if uvs is not None:
        fields += [("s", "<f4"), ("t", "<f4")]
        header += ["property float s", "property float t"]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        header += [f"property uchar {c}" for c in ("red", "green", "blue")]
    if faces is not None:
        f = np.asarray(faces, dtype="<i4").reshape(-1, 3)
        header += [f"element face {len(f)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    vert = np.zeros(len(v), dtype=fields)
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    if uvs is not None:
        uv = np.asarray(uvs, dtype="<f4").reshape(-1, 2)
        vert["s"], vert["t"] = uv[:, 0], uv[:, 1]
    if colors is not None:
        rgb = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        vert["red"], vert["green"], vert["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    out = ("\n".join(header) + "\n").encode("ascii") + vert.tobytes()
    if faces is not None:
        tri = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
        tri["n"] = 3
        tri["i"] = f
        out += tri.tobytes()
    return out
