"""Parameters of the solve plugins: each defined once, with one default (pydantic, validated).

Solvers compose these models; a solver whose formulation differs (the paper's TopBA, the
reference's alternating scheme) is a *preset*: the same fields with other defaults, made by
:func:`preset`, so a parameter reads the same everywhere. Benchmark figures live in the benchmark notes.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, create_model

from vggtface.plugin import Params


class RejectionParams(Params):
    """The track gate: the reference's fixed gate, or an adaptive first gate, and later rounds."""

    max_reproj_error: float = Field(
        8.0,
        ge=0.0,
        description="reject tracks farther than this from the start's projection (px, at the geometry resolution); 0 "
        "disables",
    )
    min_inliers: int = Field(
        256, ge=0, description="drop views with fewer inlier tracks than this (the reference's min_inlier_per_frame)"
    )
    rounds: int = Field(
        1, ge=1, le=10, description="solve rounds; each later round re-rejects the tracks against the previous solution"
    )
    adaptive_gate: float = Field(
        2.0,
        ge=0.0,
        description="if > 0, the first gate is this times the median start error of the visible tracks, clipped to [2 "
        "px, max_reproj_error] (0 = the reference's fixed gate)",
    )
    regate: float = Field(
        3.0,
        ge=0.0,
        description="gate (px) of the rounds after the first, against the previous solution (0 = max_reproj_error)",
    )


class BundleParams(RejectionParams):
    """Camera model, robust loss, stopping rules and the degeneracy guard of a bundle adjustment."""

    loss: Literal["none", "huber", "cauchy"] = Field("cauchy", description="robust loss on the reprojection error")
    loss_scale: float = Field(2.0, gt=0.0, description="robust loss scale (px): residuals beyond it are down-weighted")
    shared_intrinsics: bool = Field(
        False,
        description="one focal length for all views (the median of the backbone's); false: each view keeps its own "
        "(separate cameras, zoom, face crops)",
    )
    refine_focal: bool = Field(
        False,
        description="refine the focal length (false: hold it at the backbone's; the principal point stays fixed either "
        "way)",
    )
    focal_prior: float = Field(
        0.0,
        ge=0.0,
        description="soft prior of the focal length towards the backbone's: a relative change of this size costs as "
        "much as 1 px on every track of the view (smaller = stronger; 0 = no prior)",
    )
    max_iterations: int = Field(100, ge=1, le=10000, description="maximum solver iterations per round")
    tolerance: float = Field(3e-4, gt=0.0, description="relative cost change of a step at which the solver stops")
    guard: bool = Field(
        True,
        description="detect a degenerate solution (collapsed scale, focal drift, non-finite values, no convergence) "
        "and solve again with the focal held",
    )
    focal_bound: float = Field(
        0.25,
        ge=0.0,
        le=0.9,
        description="the focal stays within this relative change from the backbone's (a hard bound in the Ceres "
        "solvers; the guard's test; 0 = unbounded, untested)",
    )


class TrustRegionParams(Params):
    """The minimiser's trust-region strategy (the Ceres solvers and joint-lm)."""

    trust_region: Literal["auto", "dogleg", "levenberg-marquardt"] = Field(
        "auto",
        description="trust-region strategy: dogleg (a rejected step costs no new factorisation), levenberg-marquardt, "
        "or auto (dogleg with a factorising linear solver, levenberg-marquardt with an iterative one)",
    )


class TopBAParams(BundleParams):
    """The TopBA objective's Laplacian term (shared by ceres-topba and joint-lm)."""

    laplacian: Literal["uniform", "template-delta"] = Field(
        "template-delta",
        description="uniform: p_j minus its 1-ring mean (the paper); template-delta: the same on the displacement from "
        "the aligned template",
    )
    weights: Literal["uniform", "cotangent"] = Field(
        "uniform", description="ring weights of the Laplacian (cotangent computed on the template)"
    )
    lam: float = Field(
        1.5,
        ge=0.0,
        description="Laplacian weight lambda (dimensionless: a residual of d world units costs like d*sqrt(lambda) "
        "pixels-at-the-face on every track of the vertex)",
    )
    start_check: bool = Field(
        True,
        description="before the first gate, a seen vertex whose per-view candidate reprojects into the views that see "
        "it with less total error than its fused start starts from that candidate (the solve does not hinge on the "
        "fusion; a no-op after fusion=min-reprojection)",
    )
    surface: float = Field(
        0.4,
        ge=0.0,
        description="weight of the dense surface term in a refinement of the points after the solve, cameras held "
        "(dimensionless: a vertex d scene units off the backbone's depth surface costs like d*sqrt(surface) "
        "pixels-at-the-face on one track; 0 = off; needs the geometry's depth)",
    )
    surface_scale: float = Field(
        1.0, gt=0.0, description="Cauchy scale (px at the face) of the surface term's point-to-plane distances"
    )
    surface_adaptive: bool = Field(
        True,
        description="multiply the surface weight by (sigma_tracks / sigma_depth)^2, the robust scales of the tracks' "
        "and the depth's residuals at the solve (each source weighed by its own noise); false: the weight as given",
    )
    surface_per_view: bool = Field(
        True,
        description="with surface_adaptive: sigma_depth of each view's own depth map, so a depth map that fits the "
        "tracks worse than the others counts for less; false: one sigma_depth pooled over the views",
    )
    surface_degree: int = Field(
        1,
        ge=0,
        le=2,
        description="each view's depth correction fitted against the mesh: 0 a scale, 1 a scale and a tilt across the "
        "image, 2 also quadratic",
    )
    surface_shift: bool = Field(
        True,
        description="each view's depth correction may also shift the depth map (depth known up to an affine map: a "
        "relief compressed or stretched towards its median depth is undone, not fitted); a view keeps its shift only "
        "where the shift lowers its depth misfit by more than 10 %",
    )
    surface_pairs: Literal["tracked", "facing"] = Field(
        "facing",
        description="the surface term's (view, vertex) pairs: tracked = where the vertex has a used track; facing = "
        "also every view the vertex faces (the tracks' visibility rule leaves out views that see it, most often at "
        "the sides of the face); each view's depth correction is fitted on its tracked pairs either way",
    )
    silhouette: float = Field(
        10.0,
        ge=0.0,
        description="weight of the face masks' silhouette term in the refinement: a vertex projecting d px outside a "
        "view's face mask (beyond silhouette_margin) costs like a track d*sqrt(silhouette) px off; each vertex's worst "
        "view is left out; 0 = off; needs the uv stage's masks",
    )
    silhouette_margin: float = Field(
        5.0, ge=0.0, description="px outside the face mask a vertex may project at no cost (the mask's own error)"
    )
    eye_holes: bool = Field(
        True,
        description="after the refinement, slide the eye region along the surface so that the template's eye rims "
        "project onto the eye holes of the uv stage's face masks (a smooth field of UV shifts fitted to the holes, "
        "fading within a few centimetres of the eyes); needs masks with eye holes and a template with eye regions",
    )
    layout: bool = Field(
        True,
        description="after the refinement and the eye holes, take back part of the vertices' offset along the "
        "surface from the aligned template: the share that both the person's shape (judged by the offset across "
        "the surface) and the eye holes' slide say slid (the UV network's error that every view shares); needs "
        "the eye holes",
    )
    tangent_weight: float = Field(
        1.0,
        ge=1.0,
        description="weight of the Laplacian's tangential components relative to its normal one in the refinement (1 = "
        "isotropic; larger keeps triangles unfolded without smoothing the shape)",
    )
    refine_iterations: int = Field(
        2, ge=1, le=50, description="Gauss-Newton steps of the refinement (when surface > 0 or tangent_weight > 1)"
    )
    unfold: bool = Field(
        True,
        description="after the solve, untangle the faces folded against the aligned template: their vertices slide in "
        "the tangent plane back among their neighbours (the surface's shape stays); what sliding leaves folded goes "
        "where the template's 1-ring, fitted to the vertex's neighbours, puts it; a cluster still folded takes the "
        "template's patch, fitted to the vertices around it",
    )
    unfold_angle: float = Field(
        72.0,
        gt=0.0,
        le=90.0,
        description="the unfold also untangles faces whose normal is more than this many degrees from the aligned "
        "template's (90 = folded faces only; smaller also takes the nearly folded slivers)",
    )


def preset(base: type[Params], name: str, doc: str, **defaults: Any) -> type[Params]:
    """``base`` with other defaults for some of its fields (same types, bounds and help)."""
    unknown = set(defaults) - set(base.model_fields)
    if unknown:
        raise ValueError(f"preset {name}: unknown fields {sorted(unknown)}")
    fields = {}
    for key, value in defaults.items():
        info = base.model_fields[key]
        fields[key] = (info.annotation, Field(value, description=info.description, **_bounds(info)))
    model = create_model(name, __base__=base, __doc__=doc, **fields)
    model.__module__ = base.__module__
    return model


def _bounds(info) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for meta in info.metadata:
        for key in ("ge", "gt", "le", "lt", "pattern"):
            if getattr(meta, key, None) is not None:
                out[key] = getattr(meta, key)
    return out
