"""tracks: per template vertex and view, the pixel whose predicted UV matches the vertex UV.

Arrays: tracks f4 [V,N,2] (pixels at the backbone resolution h x w, centres at +0.5),
visible bool [V,N], uv_distance f4 [V,N], points f4 [V,N,3] (backbone world points at the
track). The template itself is not copied: stages that need it declare it as an input.
"""

from vggtface.contracts import ArraySpec, StageContract


def _bind(inputs):
    out = {}
    if inputs.get("geometry") is not None:
        out["V"] = int(inputs["geometry"].shape("depth")[0])
    if inputs.get("template") is not None:
        out["N"] = int(inputs["template"].shape("vertices")[0])
    return out


CONTRACT = StageContract(
    name="tracks",
    inputs=("template", "geometry", "uv"),
    summary="per-vertex 2D tracks and 3D candidates",
    bind=_bind,
    arrays={
        "tracks": ArraySpec("float32", "V,N,2"),
        "visible": ArraySpec("bool", "V,N"),
        "uv_distance": ArraySpec("float32", "V,N"),
        "points": ArraySpec("float32", "V,N,3"),
    },
)
