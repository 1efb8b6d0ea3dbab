"""solve: refined cameras and per-vertex points (bundle adjustment variants).

Arrays: points f4 [N,3], extrinsic f4 [V,3,4] (OpenCV camera-from-world), intrinsic f4
[V,3,3] (pixels at h x w, centres at +0.5), inliers bool [V,N] (tracks used at the end);
per vertex (plugins/solve/confidence.py): tracks_used i4 [N], views_seen i4 [N], residual_px f4
[N] (RMS final reprojection error of its used tracks), laplacian_share f4 [N] in [0,1] (the
Laplacian's part of its cost), confidence f4 [N] in [0,1] (see the README); optional, so a
third-party solver without them stays valid.
Attrs: ``report`` (costs, iterations, termination, reprojection RMSE px before/after, seconds).
"""

from vggtface.contracts import ArraySpec, StageContract


def _bind(inputs):
    t = inputs.get("tracks")
    if t is None:
        return {}
    v, n = t.shape("visible")
    return {"V": int(v), "N": int(n)}


def _has_report(result):
    return None if isinstance(result.attrs.get("report"), dict) else "it must return attrs['report'] (a dict)"


CONTRACT = StageContract(
    name="solve",
    inputs=("tracks", "fusion", "geometry", "template", "uv"),
    summary="bundle adjustment of cameras and vertices",
    bind=_bind,
    arrays={
        "points": ArraySpec("float32", "N,3"),
        "extrinsic": ArraySpec("float32", "V,3,4"),
        "intrinsic": ArraySpec("float32", "V,3,3"),
        "inliers": ArraySpec("bool", "V,N"),
        "tracks_used": ArraySpec("int32", "N", optional=True, help="tracks the solve used per vertex"),
        "views_seen": ArraySpec("int32", "N", optional=True, help="views whose tracks call the vertex visible"),
        "residual_px": ArraySpec(
            "float32", "N", optional=True, help="RMS final reprojection error of the used tracks (px)"
        ),
        "laplacian_share": ArraySpec(
            "float32", "N", optional=True, help="the Laplacian's share of the vertex's cost, in [0,1]"
        ),
        "confidence": ArraySpec("float32", "N", optional=True, help="combined confidence in [0,1]"),
    },
    extra_checks=(_has_report,),
)
