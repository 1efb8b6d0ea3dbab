"""Parameter models shared by the solve plugins (pydantic, validated, every field with help)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from vggtface.plugin import Params


class RejectionParams(Params):
    """The reference's track gate."""

    max_reproj_error: float = Field(
        8.0, ge=0.0, description="reject tracks farther than this from the start's projection (px, at the geometry resolution); 0 disables"
    )
    min_inliers: int = Field(256, ge=0, description="drop views with fewer inlier tracks than this (the reference's min_inlier_per_frame)")
    rounds: int = Field(1, ge=1, le=10, description="solve rounds; each later round re-rejects the tracks against the previous solution")
    adaptive_gate: float = Field(
        0.0,
        ge=0.0,
        description="if > 0, the first gate is this times the median start error of the visible tracks, clipped to [2 px, max_reproj_error] (0 = the fixed reference gate)",
    )
    regate: float = Field(
        0.0, ge=0.0, description="gate (px) of the rounds after the first, against the previous solution (0 = max_reproj_error)"
    )


class BundleParams(RejectionParams):
    """Camera model, robust loss and stopping rules of a bundle adjustment."""

    loss: Literal["none", "huber", "cauchy"] = Field("none", description="robust loss on the reprojection error")
    loss_scale: float = Field(2.0, gt=0.0, description="robust loss scale (px): residuals beyond it are down-weighted")
    shared_intrinsics: bool = Field(False, description="one camera (one focal length) for all views (one phone or one video)")
    refine_focal: bool = Field(True, description="refine the focal length (the principal point stays fixed)")
    focal_prior: float = Field(
        0.0,
        ge=0.0,
        description="soft prior of the focal length towards the backbone's: a relative change of this size costs as much as 1 px on every track of the view (smaller = stronger; 0 = no prior)",
    )
    max_iterations: int = Field(100, ge=1, le=10000, description="maximum solver iterations per round")
    tolerance: float = Field(1e-10, gt=0.0, description="relative cost change at which the solver stops")


class CeresOptions(Params):
    """Options of the Ceres minimiser (ceres-ba, ceres-topba)."""

    trust_region: Literal["dogleg", "levenberg-marquardt"] = Field(
        "dogleg",
        description="Ceres trust-region strategy: dogleg (default; a rejected step costs no new factorisation: FLAME hard-16 TopBA 2.7 -> 1.4 s, the other cases unchanged) or levenberg-marquardt",
    )
