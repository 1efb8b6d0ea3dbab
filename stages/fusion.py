"""fusion: one initial 3D point per template vertex.

Arrays: points f4 [N,3] (world = view 0, backbone scale), seen bool [N] (seen by at least
one view; unseen vertices come from the template aligned to the seen ones, never the origin).
"""

from vggtface.contracts import ArraySpec, StageContract


def _bind(inputs):
    t = inputs.get("template")
    return {"N": int(t.shape("vertices")[0])} if t is not None else {}


CONTRACT = StageContract(
    name="fusion",
    inputs=("template", "tracks", "geometry"),
    summary="initial per-vertex points",
    bind=_bind,
    arrays={
        "points": ArraySpec("float32", "N,3"),
        "seen": ArraySpec("bool", "N"),
    },
)
