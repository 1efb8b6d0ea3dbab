"""uv: per-pixel template UV and a face mask per view (Pixel3DMM by default).

Arrays: uv f4 [V,hu,wu,2] (template UV in [0,1], Pixel3DMM's layout), mask f4 [V,hu,wu] in
[0,1] (soft face mask; the tracks stage thresholds it), optionally occluder f4 [V,hu,wu] in [0,1]
(what may hide the face or border it: hair, hat, glasses, ears, neck; the solve's silhouette
counts it as inside). All on the square crop.
"""

import numpy as np

from vggtface.contracts import ArraySpec, StageContract
from vggtface.stages.geometry import _bind


def _mask_range(result):
    for name in ("mask", "occluder"):
        m = result.arrays.get(name)
        if m is not None and m.size and (float(np.min(m)) < 0.0 or float(np.max(m)) > 1.0):
            return f"the array '{name}' must lie in [0, 1]"
    return None


CONTRACT = StageContract(
    name="uv",
    inputs=("frames",),
    summary="per-pixel template UV and face mask",
    bind=_bind,
    arrays={
        "uv": ArraySpec("float32", "V,hu,wu,2"),
        "mask": ArraySpec("float32", "V,hu,wu"),
        "occluder": ArraySpec(
            "float32", "V,hu,wu", optional=True, help="what may hide the face (hair, hat, glasses, ears, neck)"
        ),
    },
    extra_checks=(_mask_range,),
)
