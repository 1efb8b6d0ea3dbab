"""pycolmap bundle adjustment of our arrays: a Reconstruction built from the tracks, colmap's
C++ reprojection costs in a ``pyceres.Problem``, solved with ``pyceres.solve``.

pycolmap 4.2.1 / pyceres 2.6 facts used here (checked by introspection):
- one camera per view (or one shared), each with a trivial rig and frame (frame id = image id);
- the reprojection residual blocks are [point3D.xyz (3), rig_from_world.params (7: quaternion
  xyzw + t), camera.params (SIMPLE_PINHOLE: f, cx, cy)]; ``point3D.xyz``,
  ``frame.rig_from_world.params`` and ``camera.params`` are views of the parameter blocks;
- gauge ``TWO_CAMS_FROM_WORLD``: the first image's pose is constant, and for the next image one
  translation coordinate (the largest of the pair's baseline) is fixed; this fixes the scale;
- a point must have at least two observations;
- ``CeresBundleAdjuster.solve()`` picks DENSE_SCHUR below 50 images and deadlocks with Python
  cost functions when multithreaded: we always call ``pyceres.solve`` with our own options.
Pixel convention: colmap's (centres at +0.5), the same as ours, so tracks go in unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cameras import start_intrinsics


@dataclass
class CeresBundle:
    """A pycolmap reconstruction + its Ceres problem for the given start and inlier tracks."""

    rec: object
    adjuster: object
    problem: object
    point_ids: np.ndarray  # [N] colmap point id, -1 where the vertex is not in the BA
    camera_ids: np.ndarray  # [V]
    active: np.ndarray  # [V] views in the problem
    focal0: np.ndarray  # [V] backbone focal (prior mean)
    keep_alive: list = field(default_factory=list)
    _blocks: list | None = None

    @property
    def in_ba(self) -> np.ndarray:
        return self.point_ids >= 0

    def point_blocks(self) -> list:
        """Each vertex's parameter block [3] (a view of its point3D.xyz), None outside the BA; looked up once."""
        if self._blocks is None:
            points = self.rec.points3D
            self._blocks = [points[i].xyz if i >= 0 else None for i in self.point_ids.tolist()]
        return self._blocks

    def points(self, fallback: np.ndarray) -> np.ndarray:
        """Solved points [N,3]; vertices outside the BA keep ``fallback``."""
        out = np.array(fallback, dtype=np.float64, copy=True)
        blocks = self.point_blocks()
        index = np.flatnonzero(self.in_ba)
        if len(index):
            out[index] = np.stack([blocks[j] for j in index.tolist()])
        return out

    def cameras(self, extrinsic0: np.ndarray, intrinsic0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Solved (extrinsic [V,3,4], intrinsic [V,3,3]); inactive views keep their start."""
        ext = np.array(extrinsic0, dtype=np.float64, copy=True)
        intr = np.array(intrinsic0, dtype=np.float64, copy=True)
        shared = bool(np.all(self.camera_ids == self.camera_ids[0])) and len(self.camera_ids) > 1
        for i in range(len(self.active)):
            if self.active[i]:
                ext[i] = self.rec.images[i + 1].cam_from_world().matrix()
            if self.active[i] or shared:
                intr[i] = self.rec.cameras[int(self.camera_ids[i])].calibration_matrix()
        return ext, intr


def build_bundle(
    objective,
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    image_size: tuple[int, int],
    hold_cameras: bool = False,
) -> CeresBundle:
    """Build the reconstruction and the Ceres problem of an Objective's reprojection terms (and
    its focal prior). A vertex enters the BA with its used tracks (at least two); views with
    none are left out. The Laplacian term is added by the caller (ceres_topba). ``hold_cameras``:
    every pose and focal constant, only the points move.
    """
    import pycolmap
    import pyceres

    use = objective.used
    tracks = objective.tracks
    v, n = use.shape
    w, h = image_size
    active = use.any(1)
    shared = objective.shared_intrinsics
    k0 = start_intrinsics(intrinsic, active, shared)
    rec = pycolmap.Reconstruction()
    camera_ids = np.arange(1, v + 1) if not shared else np.ones(v, dtype=np.int64)
    for i in range(1 if shared else v):
        k = k0[i]
        rec.add_camera_with_trivial_rig(
            pycolmap.Camera(
                model="SIMPLE_PINHOLE",
                width=w,
                height=h,
                params=[k[0, 0], k[0, 2], k[1, 2]],
                camera_id=int(camera_ids[i]),
            )
        )
    pos = np.full((v, n), -1, dtype=np.int64)
    for i in range(v):
        idx = np.flatnonzero(use[i])
        pos[i, idx] = np.arange(len(idx))
        img = pycolmap.Image(
            name=f"view_{i:03d}",
            keypoints=tracks[i, idx].astype(np.float64),
            camera_id=int(camera_ids[i]),
            image_id=i + 1,
        )
        e = extrinsic[i]
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(e[:, :3]), e[:, 3]))
    point_ids = np.full(n, -1, dtype=np.int64)
    vert, view = np.nonzero(use.T)  # observations grouped by vertex
    starts = np.searchsorted(vert, np.arange(n + 1))
    image_ids = (view + 1).tolist()
    point2d = pos[view, vert].tolist()
    xyz = np.asarray(points, dtype=np.float64)
    for j in np.flatnonzero(np.diff(starts) > 0).tolist():
        track = pycolmap.Track()
        for k in range(starts[j], starts[j + 1]):
            track.add_element(image_ids[k], point2d[k])
        point_ids[j] = rec.add_point3D(xyz[j], track)

    opts = pycolmap.BundleAdjustmentOptions()
    opts.print_summary = False
    opts.refine_focal_length = bool(objective.refine_focal) and not hold_cameras
    opts.refine_principal_point = False
    opts.refine_extra_params = False
    opts.ceres.loss_function_type = {
        "none": pycolmap.LossFunctionType.TRIVIAL,
        "huber": pycolmap.LossFunctionType.HUBER,
        "cauchy": pycolmap.LossFunctionType.CAUCHY,
    }[objective.loss]
    opts.ceres.loss_function_scale = float(objective.loss_scale)
    opts.ceres.auto_select_solver_type = False
    config = pycolmap.BundleAdjustmentConfig()
    for i in np.flatnonzero(active):
        config.add_image(int(i + 1))
    if hold_cameras:
        for i in np.flatnonzero(active):
            config.set_constant_rig_from_world_pose(rec.images[int(i + 1)].frame_id)
    else:
        config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(opts, config, rec)
    problem = adjuster.problem
    bundle = CeresBundle(rec, adjuster, problem, point_ids, camera_ids, active, objective.focal0)
    if objective.refine_focal and objective.focal_bound > 0 and not hold_cameras:
        # the focal stays within focal_bound of the backbone's: the focal/distance valley, in
        # which a positions-Laplacian wins by shrinking the face, is closed beyond it
        for g in objective.prior_groups():
            cam = rec.cameras[int(camera_ids[g[0]])]
            if problem.has_parameter_block(cam.params) and not problem.is_parameter_block_constant(cam.params):
                f0 = float(np.median(objective.focal0[g]))
                if not np.isfinite(f0) or f0 <= 0:  # no bound around a meaningless focal (the guard reports it)
                    continue
                problem.set_parameter_lower_bound(cam.params, 0, f0 * (1.0 - objective.focal_bound))
                problem.set_parameter_upper_bound(cam.params, 0, f0 * (1.0 + objective.focal_bound))
    if objective.focal_prior > 0 and objective.refine_focal and not hold_cameras:
        for g in objective.prior_groups():
            cam = rec.cameras[int(camera_ids[g[0]])]
            f0, sigma = objective.prior_sigma(g)
            cost = pyceres.factors.NormalPrior(
                np.array([f0, cam.params[1], cam.params[2]]), np.diag([sigma**2, 1.0, 1.0])
            )
            bundle.keep_alive.append(cost)
            problem.add_residual_block(cost, None, [cam.params])
    return bundle


ITERATIVE_SOLVERS = ("CGNR", "ITERATIVE_SCHUR")


def resolve_trust_region(trust_region: str, linear_solver: str) -> str:
    """``auto``: dogleg with a factorising linear solver, levenberg-marquardt with an iterative
    one (Ceres' dogleg needs the exact Gauss-Newton step)."""
    if trust_region == "auto":
        return "levenberg-marquardt" if linear_solver in ITERATIVE_SOLVERS else "dogleg"
    return trust_region


def solver_options(
    max_iterations: int,
    tolerance: float,
    linear_solver: str = "SPARSE_SCHUR",
    threads: int = 1,
    trust_region: str = "auto",
    forcing: float = 0.1,
):
    """pyceres.SolverOptions for our problems (never DENSE_SCHUR; single thread by default).

    ``trust_region``: ``dogleg`` (traditional dogleg, initial radius 1e5: after a rejected step
    it shrinks the radius and reuses the Gauss-Newton and Cauchy steps, so it costs no
    factorisation), ``levenberg-marquardt`` (initial radius 1e8, close to Gauss-Newton; every
    rejected step costs a new linear solve) or ``auto`` (resolve_trust_region). ``forcing``: the
    iterative linear solvers stop when the linear residual has fallen by this factor (Ceres'
    ``eta``); the factorising ones ignore it.
    """
    import pyceres

    trust_region = resolve_trust_region(trust_region, linear_solver)
    so = pyceres.SolverOptions()
    so.linear_solver_type = getattr(pyceres.LinearSolverType, linear_solver)
    so.num_threads = int(threads)
    so.max_num_iterations = int(max_iterations)
    so.function_tolerance = float(tolerance)
    so.gradient_tolerance = 1e-12
    so.parameter_tolerance = 1e-12
    so.eta = float(forcing)
    # large initial regions (close to Gauss-Newton) and non-monotonic steps: a face BA starts
    # near its optimum, and the focal/distance valley is crossed in far fewer iterations
    if trust_region == "dogleg":
        so.trust_region_strategy_type = pyceres.TrustRegionStrategyType.DOGLEG
        so.dogleg_type = pyceres.DoglegType.TRADITIONAL_DOGLEG
        so.initial_trust_region_radius = 1e5
    elif trust_region == "levenberg-marquardt":
        so.trust_region_strategy_type = pyceres.TrustRegionStrategyType.LEVENBERG_MARQUARDT
        so.initial_trust_region_radius = 1e8
    else:
        raise ValueError(f"unknown trust region strategy {trust_region!r}")
    so.use_nonmonotonic_steps = True
    so.minimizer_progress_to_stdout = False
    so.logging_type = pyceres.LoggingType.SILENT
    return so


def run_solver(bundle: CeresBundle, options) -> dict:
    """pyceres.solve (releases the GIL); returns iterations, termination message, ceres costs
    and the cost after every iteration (``cost_history``: the start first, the final cost last)."""
    import pyceres

    if not options.IsValid(""):
        raise RuntimeError("invalid Ceres solver options (linear solver not available in this Ceres build?)")
    history: list[float] = []

    class CostHistory(pyceres.IterationCallback):
        """Records Ceres' cost (1/2 sum rho) after every iteration."""

        def __call__(self, it):
            history.append(float(it.cost))
            return pyceres.CallbackReturnType.SOLVER_CONTINUE

    recorder = CostHistory()
    options.callbacks = [recorder]
    summary = pyceres.SolverSummary()
    pyceres.solve(options, bundle.problem, summary)
    if not history or history[-1] != float(summary.final_cost):
        history.append(float(summary.final_cost))
    if summary.termination_type == pyceres.TerminationType.FAILURE:
        raise RuntimeError(f"Ceres failed: {summary.message}")
    return {
        "iterations": int(summary.num_successful_steps + summary.num_unsuccessful_steps),
        "termination": f"{summary.termination_type.name}: {summary.message}",
        "cost_history": history,
        "ceres_initial_cost": float(summary.initial_cost),
        "ceres_final_cost": float(summary.final_cost),
        "linear_solver": summary.linear_solver_type_used.name,
        "ceres_seconds": {
            "total": float(summary.total_time_in_seconds),
            "linear_solver": float(summary.linear_solver_time_in_seconds),
            "residual_evaluation": float(summary.residual_evaluation_time_in_seconds),
            "jacobian_evaluation": float(summary.jacobian_evaluation_time_in_seconds),
            "preprocessor": float(summary.preprocessor_time_in_seconds),
        },
    }
