"""The refinement after a TopBA solve: the points solved again with the cameras held, under the
dense surface term (surface.py) and the Laplacian's tangential weight (tangential.py), then
the folds left untangled (unfold.py, ``unfold``).

    E = 1/2 sum_{ij used} rho(||pi_i(p_j) - q_ij||^2) + E_L + E_s + E_o

over the vertices and each view's depth correction (surface.py; E_o: the face masks' silhouette,
silhouette.py, where the uv stage gave masks): the cameras, the used tracks,
the loss, mu and the Laplacian target b are the solve's last round's (objective.py), so with
``surface`` 0 and ``tangent_weight`` 1 it is the solve's own objective with the cameras held.
View i's surface weight is gamma_i = surface * (sigma_t / sigma_d,i)^2 (``adaptive``; clipped to
[1/RATIO_CLIP, RATIO_CLIP] times ``surface``): sigma_t and sigma_d,i are the robust per-coordinate
scales (1.4826 x median) of the used tracks' reprojection errors and of view i's tracked surface
pairs' point-to-plane distances in pixels at the face, both at the solve's points and the first
correction fit, so each source, and each depth map, is weighed by the inverse of its own noise:
a depth map that disagrees with the tracks' reconstruction by more than the tracks disagree with
themselves counts for less. A view with fewer than ``MIN_VIEW_PAIRS`` such pairs, and every view
without ``per_view``, takes sigma_d pooled over all views' pairs. Gauss-Newton with the losses' reweighting
(rho'): each step solves (B + mu L^T W L) dx = -g, B the 3 x 3 blocks of the reprojection and
surface rows per vertex, by conjugate gradients preconditioned with one sparse LU of the scalar
matrix diag(tr B_j / 3) + mu (1 + 2t)/3 L^T L applied to x, y and z, with the corrections
eliminated (their Schur complement, a few numbers per view). A step that raises E (the
surface pairs, normals and corrections of its linearisation held) is halved, up to
``HALVINGS`` times. It stops after ``refine_iterations`` steps or when E falls by less than
``REFINE_TOLERANCE`` (relative). Lengths in the backbone's units, residuals in pixels at the
geometry resolution.

Its own guard: the refined points are kept only if they are finite, their reprojection RMSE over
the used tracks is at most ``RMSE_LIMIT`` times the solve's (+0.5 px), their RMS radius within
``SCALE_DRIFT`` of the solve's, no view's depth scale is more than ``MAX_DEPTH_CORRECTION`` off
the views' common one (surface.py, ``relative_scales``: a depth map that far from the others is
not this capture's; the common scale is the solved scene's against the backbone's depth units,
reported as ``depth_common_scale``), and fewer views were left out of the surface term for
their scale (surface.py, ``MAX_SCALE_OFF``: a motion-blurred frame's depth) than took part in
it; otherwise the solve's points are kept (their folds still untangled, when ``unfold``) and the
report says why (a warning the CLI prints). The views left out are in the report
(``depth_off_scale``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vggtface.geometry import project_views, vertex_normals

from .laplacian import aligned_template
from .robust_loss import rho as robust_rho
from .robust_loss import rho_prime as robust_weight
from .silhouette import excesses, far_outside, silhouette_term
from .surface import SurfaceMaps, cauchy_costs, linearise, relative_scales, scale_offsets, surface_cost
from .tangential import (
    apply_weights,
    tangential_cost,
    tangential_gradient,
    tangential_weights,
)
from .unfold import unfold

HALVINGS = 4
REFINE_TOLERANCE = 1e-4
RATIO_CLIP = 10.0
"""The variance ratio of the adaptive surface weight is clipped to [1/RATIO_CLIP, RATIO_CLIP]."""
MIN_VIEW_PAIRS = 30
"""A view with fewer tracked surface pairs than this takes the pooled depth scale for its weight."""
CG_TOLERANCE = 3e-2
"""Each step's conjugate gradients stop when the residual has fallen by this factor."""
RMSE_LIMIT = 1.5
SCALE_DRIFT = 0.05
MAX_DEPTH_CORRECTION = 0.2


@dataclass
class RefineSettings:
    """What the refinement minimises (module doc): surface weight gamma, its Cauchy scale (px),
    the per-view correction's degree, the tangential weight t, the step count; ``surface_untracked``:
    the surface term also takes the views the vertex faces without a used track (surface.py);
    ``eye_holes``: the eyes' rims are slid onto the face masks' eye holes after it (eye_holes.py);
    ``layout``: then the layout along the surface is shrunk towards the template's (layout.py);
    ``per_view``: each view's surface weight from its own depth's residual scale (module doc)."""

    surface: float = 0.0
    surface_scale: float = 1.0
    surface_degree: int = 1
    tangent_weight: float = 1.0
    iterations: int = 3
    adaptive: bool = True
    unfold: bool = False
    unfold_angle: float = 72.0
    surface_shift: bool = False
    surface_untracked: bool = False
    silhouette: float = 0.0
    silhouette_margin: float = 5.0
    eye_holes: bool = False
    layout: bool = False
    per_view: bool = False

    @property
    def active(self) -> bool:
        return (
            self.surface > 0
            or self.tangent_weight != 1.0
            or self.unfold
            or self.silhouette > 0
            or self.eye_holes
            or self.layout
        )


def _reprojection(points, extrinsic, intrinsic, tracks, used, loss, scale, jacobians: bool = True):
    """(cost, the used tracks' Gauss-Newton blocks sum_i w J^T J [N,3,3] and gradient sum_i w J^T r
    [N,3]) over all views at once (w = rho'(||r||^2), J = d pi_i / d p_j); the cost alone when not
    ``jacobians``."""
    rot = extrinsic[:, :, :3]
    cam = np.matmul(points[None], np.transpose(rot, (0, 2, 1))) + extrinsic[:, None, :, 3]  # [V,N,3]
    z = np.where(np.abs(cam[..., 2]) < 1e-12, 1e-12, cam[..., 2])
    uv = cam[..., :2] / z[..., None]
    f = (0.5 * (intrinsic[:, 0, 0] + intrinsic[:, 1, 1]))[:, None]
    res = f[..., None] * uv + intrinsic[:, None, :2, 2] - tracks
    s = np.where(used, np.where(cam[..., 2] > 0, np.sum(res * res, axis=-1), np.inf), 0.0)
    cost = 0.5 * float(np.sum(np.where(used, robust_rho(s, loss, scale), 0.0)))
    if not jacobians:
        return cost, None, None
    w = np.where(used & np.isfinite(s), robust_weight(np.where(np.isfinite(s), s, 0.0), loss, scale), 0.0)
    # vertex-major [N,V,...] so that the blocks are one batched product over the 2V rows of a vertex
    zt, uvt, ft = z.T, np.transpose(uv, (1, 0, 2)), f.T
    # d px / d p = [f/z, 0, -f u/z; 0, f/z, -f v/z] R: each row f/z R_a - f u_a/z R_z, for every view at once
    scale_xy = (ft / zt)[..., None, None]  # [N,V,1,1]
    scale_z = (-ft[..., None] * uvt / zt[..., None])[..., None]  # [N,V,2,1]
    jac = scale_xy * rot[None, :, :2, :] + scale_z * rot[None, :, 2:3, :]  # [N,V,2,3]
    n, v = zt.shape
    jac = jac.reshape(n, 2 * v, 3)  # [N,2V,3]
    wjac = jac * np.repeat(w.T, 2, axis=1)[..., None]
    blocks = np.matmul(np.transpose(wjac, (0, 2, 1)), jac)
    grad = np.matmul(np.transpose(wjac, (0, 2, 1)), np.transpose(res, (1, 0, 2)).reshape(n, 2 * v, 1))[..., 0]
    return cost, blocks, grad


def _residual_scales(
    points, extrinsic, intrinsic, tracks, used, lin
) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(sigma_t, sigma_d px, sigma_d of each view px [V] (NaN below ``MIN_VIEW_PAIRS``), the
    surface pairs' point-to-plane distances px [M]): robust per-coordinate scales (1.4826 x
    median) of the used tracks' reprojection errors and of the surface pairs' distances in pixels at
    the face, the depth's over the pairs with a used track (those that fitted the depth corrections)."""
    px, z = project_views(points, intrinsic, extrinsic)
    err = np.linalg.norm(px - tracks, axis=-1)[used & (z > 0)]
    sigma_t = 1.4826 * float(np.median(err)) / np.sqrt(2.0) if err.size else 0.0
    n_views = len(extrinsic)
    if not len(lin.residual):
        return sigma_t, 0.0, np.full(n_views, np.nan), np.zeros(0)
    f = 0.5 * (intrinsic[lin.view, 0, 0] + intrinsic[lin.view, 1, 1])
    zs = np.einsum("mi,mi->m", extrinsic[lin.view, 2, :3], points[lin.vertex]) + extrinsic[lin.view, 2, 3]
    dist = np.abs(lin.residual) * f / np.maximum(zs, 1e-12)
    tracked = lin.tracked if lin.tracked is not None and lin.tracked.any() else np.ones(len(dist), bool)
    sigma_d = 1.4826 * float(np.median(dist[tracked]))
    views, dist_tracked = lin.view[tracked], dist[tracked]  # view-major, as linearise makes the pairs
    starts = np.searchsorted(views, np.arange(n_views + 1))
    sigma_views = np.full(n_views, np.nan)
    for i in np.flatnonzero(np.diff(starts) >= MIN_VIEW_PAIRS):  # one median per view
        sigma_views[i] = 1.4826 * float(np.median(dist_tracked[starts[i] : starts[i + 1]]))
    return sigma_t, sigma_d, sigma_views, dist


def _weight_ratios(
    sigma_t: float, sigma_d: float, sigma_views: np.ndarray, settings: RefineSettings
) -> np.ndarray:
    """Each view's factor on the surface weight [V] (module doc): (sigma_t / sigma_d,i)^2 with the
    view's own depth scale (``per_view``; the pooled sigma_d for a view with too few pairs), or one
    (sigma_t / sigma_d)^2 for all; clipped to [1/RATIO_CLIP, RATIO_CLIP]; ones without ``adaptive``."""
    if not settings.adaptive:
        return np.ones(len(sigma_views))
    sigma = np.full(len(sigma_views), sigma_d)
    if settings.per_view:
        sigma = np.where(np.isfinite(sigma_views), sigma_views, sigma)
    return np.clip((sigma_t / np.maximum(sigma, 1e-12)) ** 2, 1.0 / RATIO_CLIP, RATIO_CLIP)


class _SumBy:
    """Sums of per-pair values [M,...] per ``index`` [M] into [n,...]: one sparse 0/1 matrix [n,M]
    built once, applied to every component at once."""

    def __init__(self, index: np.ndarray, n: int):
        import scipy.sparse as sp

        m = len(index)
        self.n = n
        self.matrix = sp.csr_matrix((np.ones(m), (index, np.arange(m))), shape=(n, m))

    def __call__(self, values: np.ndarray) -> np.ndarray:
        flat = np.asarray(values, dtype=np.float64).reshape(len(values), int(np.prod(values.shape[1:])))
        return np.asarray(self.matrix @ flat).reshape((self.n,) + values.shape[1:])


class _CorrectionBlock:
    """The per-view depth corrections c [V,k] eliminated from one Gauss-Newton step.

    With J_p = n_j^T and J_c = dr_dc * basis for each surface pair, weights w: H_cc per view
    (k x k), H_cp and the gradient g_c; the points' system is the Schur complement
    H_pp - H_pc H_cc^-1 H_cp, and dc = -H_cc^-1 (g_c + H_cp dx)."""

    def __init__(self, lin, views: int, by_vertex: _SumBy):
        self.lin = lin
        self.by_view = _SumBy(lin.view, views)
        self.by_vertex = by_vertex
        jc = lin.dr_dc[:, None] * lin.basis  # [M,k]
        k = jc.shape[1]
        self.wj = lin.weight[:, None] * jc
        hcc = self.by_view(self.wj[:, :, None] * jc[:, None, :])  # [V,k,k]
        hcc += np.eye(k)[None] * (1e-9 * np.maximum(np.trace(hcc, axis1=1, axis2=2) / k, 1e-300))[:, None, None]
        hcc[~lin.views] = np.eye(k)
        self.hcc_inv = np.linalg.inv(hcc)
        self.gc = self.by_view(self.wj * lin.residual[:, None])  # [V,k]
        self.nv = lin.normals[lin.vertex]

    def _hcp(self, x: np.ndarray) -> np.ndarray:
        """H_cp x [V,k] for point increments x [N,3]."""
        along = np.einsum("mk,mk->m", self.nv, x[self.lin.vertex])
        return self.by_view(self.wj * along[:, None])

    def _hpc(self, y: np.ndarray) -> np.ndarray:
        """H_pc y [N,3] for correction increments y [V,k]."""
        return self.by_vertex(np.einsum("mk,mk->m", self.wj, y[self.lin.view])[:, None] * self.nv)

    def schur(self, x: np.ndarray) -> np.ndarray:
        return self._hpc(np.einsum("vab,vb->va", self.hcc_inv, self._hcp(x)))

    def schur_rhs(self) -> np.ndarray:
        return self._hpc(np.einsum("vab,vb->va", self.hcc_inv, self.gc))

    def corrections(self, dx: np.ndarray) -> np.ndarray:
        dc = -np.einsum("vab,vb->va", self.hcc_inv, self.gc + self._hcp(dx))
        dc[~self.lin.views] = 0.0
        return dc


def _pcg(matvec, precondition, b: np.ndarray, rtol: float = 1e-3, max_iter: int = 200) -> tuple[np.ndarray, int]:
    """Preconditioned conjugate gradients for a symmetric positive definite operator on [N,3] arrays."""
    x = np.zeros_like(b)
    r = b.copy()
    z = precondition(r)
    p = z.copy()
    rz = float(np.sum(r * z))
    bnorm = float(np.sqrt(np.sum(b * b))) + 1e-300
    for it in range(1, max_iter + 1):
        q = matvec(p)
        pq = float(np.sum(p * q))
        if pq <= 0:
            return x, it
        alpha = rz / pq
        x += alpha * p
        r -= alpha * q
        if np.sqrt(np.sum(r * r)) <= rtol * bnorm:
            return x, it
        z = precondition(r)
        rz_new = float(np.sum(r * z))
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, max_iter


def refine_points(
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    tracks: np.ndarray,
    used: np.ndarray,
    faces: np.ndarray,
    template: np.ndarray,
    image_size: tuple[int, int],
    lap,
    target: np.ndarray,
    mu: float,
    loss: str,
    loss_scale: float,
    settings: RefineSettings,
    maps: SurfaceMaps | None,
    outline: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """The refined points [N,3] and the refinement's report entry (module doc); ``outline`` [V,h,w]
    the views' outline distances (silhouette.py), None when there are no masks."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    t0 = time.perf_counter()
    p = np.array(points, dtype=np.float64)
    n = len(p)
    lap = lap.tocsr()
    lap_t = lap.T.tocsr()
    t = float(settings.tangent_weight)
    w_tan = None
    if t != 1.0:
        w_tan = tangential_weights(vertex_normals(aligned_template(template, p, used.any(0)), faces), t)
    surface_on = settings.surface > 0 and maps is not None
    outline_on = settings.silhouette > 0 and outline is not None

    last_excess: list = []  # (points, excesses there): each step asks again at the point it accepted

    def excess_at(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not last_excess or not np.array_equal(last_excess[0], q):
            last_excess[:] = [q.copy(), excesses(q, extrinsic, intrinsic, outline, settings.silhouette_margin)]
        return last_excess[1]

    # the patches the solve's points put far outside are taken for covered (silhouette.py)
    covered = (
        far_outside(p, extrinsic, intrinsic, outline, settings.silhouette_margin, faces, excess_at(p))
        if outline_on
        else np.zeros(n, bool)
    )
    held = ~covered if covered.any() else None  # None: the term holds every vertex

    def silhouette(q: np.ndarray, jacobians: bool = True):
        if not outline_on:
            return 0.0, None, None, 0
        return silhouette_term(
            q,
            extrinsic,
            intrinsic,
            outline,
            settings.silhouette_margin,
            settings.silhouette,
            jacobians,
            held,
            excess_at(q),
        )
    gamma = None  # the surface term's weight, set at the first linearisation
    sigma_t = sigma_d = sigma_views = None
    lap_scalar = (lap_t @ lap).tocsc() * (mu * (1.0 + 2.0 * t) / 3.0)

    def energy(q: np.ndarray, lin, corr) -> tuple[float, float, float, float]:
        e_rep = _reprojection(q, extrinsic, intrinsic, tracks, used, loss, loss_scale, jacobians=False)[0]
        e_sil = silhouette(q, jacobians=False)[0]
        e_lap = tangential_cost(q, lap, target, mu, w_tan)
        e_srf = (
            surface_cost(
                maps,
                lin,
                q,
                extrinsic,
                intrinsic,
                image_size,
                gamma,
                settings.surface_scale,
                settings.surface_degree,
                corr,
                settings.surface_shift,
            )
            if lin is not None
            else 0.0
        )
        return e_rep, e_lap, e_srf, e_sil

    history = []
    termination = "iterations"
    pairs = untracked_pairs = 0
    correction, views, shift_views = None, None, None
    off_scale = None
    first = None
    lu = None
    lin = None
    outside_before = 0  # pairs outside the masks at the solve's points: the first step's linearisation counts them
    # with nothing but the unfold to do, the solve's optimum stands
    steps = settings.iterations if (surface_on or outline_on or t != 1.0) else 0
    for it in range(steps):
        e_rep, blocks, grad = _reprojection(p, extrinsic, intrinsic, tracks, used, loss, loss_scale)
        e_sil, sil_blocks, sil_grad, outside = silhouette(p)
        if it == 0:
            outside_before = outside
        if sil_blocks is not None:
            blocks += sil_blocks
            grad += sil_grad
        lin = corr_sys = None
        e_srf = 0.0
        if surface_on:
            lin = linearise(
                maps,
                p,
                faces,
                extrinsic,
                intrinsic,
                used,
                image_size,
                1.0 if gamma is None else gamma,
                settings.surface_scale,
                settings.surface_degree,
                correction,
                views,
                settings.surface_shift,
                shift_views,
                untracked=settings.surface_untracked,
            )
            if gamma is None:  # the first linearisation sets the weight (module doc)
                off_scale = lin.off_scale
                sigma_t, sigma_d, sigma_views, dist = _residual_scales(p, extrinsic, intrinsic, tracks, used, lin)
                gamma = settings.surface * _weight_ratios(sigma_t, sigma_d, sigma_views, settings)
                pair_gamma = gamma[lin.view]
                lin.weight *= pair_gamma
                lin.cost = float(np.sum(pair_gamma * cauchy_costs(dist * dist, settings.surface_scale)))
            nv = lin.normals[lin.vertex]
            by_vertex = _SumBy(lin.vertex, n)
            blocks += by_vertex(lin.weight[:, None, None] * nv[:, :, None] * nv[:, None, :])
            grad += by_vertex((lin.weight * lin.residual)[:, None] * nv)
            e_srf, pairs, correction, views = lin.cost, len(lin.vertex), lin.correction, lin.views
            untracked_pairs = int(np.count_nonzero(~lin.tracked))
            shift_views = lin.shift_views
            corr_sys = _CorrectionBlock(lin, len(extrinsic), by_vertex)
        e_lap = tangential_cost(p, lap, target, mu, w_tan)
        total = e_rep + e_lap + e_srf + e_sil
        if first is None:
            first = {"reprojection": e_rep, "laplacian": e_lap, "surface": e_srf}
            if outline_on:
                first["silhouette"] = e_sil
        grad += tangential_gradient(p, lap, target, mu, w_tan)
        diag = np.trace(blocks, axis1=1, axis2=2) / 3.0
        if lu is None:  # the first step's scalar matrix preconditions every step (B changes little)
            ridge = 1e-9 * max(float(np.mean(diag)), mu)
            lu = splu(
                (lap_scalar + sp.diags(diag + ridge)).tocsc(),
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )

        def matvec(x: np.ndarray, blocks=blocks, ridge=ridge, corr_sys=corr_sys) -> np.ndarray:
            out = np.einsum("nab,nb->na", blocks, x) + ridge * x + mu * (lap_t @ apply_weights(w_tan, lap @ x))
            return out - corr_sys.schur(x) if corr_sys is not None else out

        rhs = -grad + (corr_sys.schur_rhs() if corr_sys is not None else 0.0)
        dx, cg_steps = _pcg(matvec, lu.solve, rhs, CG_TOLERANCE)
        dc = corr_sys.corrections(dx) if corr_sys is not None else None
        step = 1.0
        for _ in range(HALVINGS + 1):
            cand = p + step * dx
            cand_corr = correction + step * dc if dc is not None else None
            last = energy(cand, lin, cand_corr)
            new = sum(last)
            if np.isfinite(new) and new <= total:
                break
            step *= 0.5
        else:
            termination = "no descent"
            break
        p = cand
        if dc is not None:
            correction = cand_corr
        history.append({"cost": total, "cost_after": new, "step": step, "cg_steps": cg_steps})
        if (total - new) <= REFINE_TOLERANCE * max(total, 1e-300):
            termination = "converged"
            break
    if history:  # the last accepted step's energies
        e_rep, e_lap, e_srf, e_sil = last
    else:
        e_rep, e_lap, e_srf, e_sil = energy(p, lin, correction)
    if first is None:
        first = {"reprojection": e_rep, "laplacian": e_lap, "surface": e_srf}
        if outline_on:
            first["silhouette"] = e_sil
    outside_after = silhouette(p, jacobians=False)[3]
    untangled = None
    if settings.unfold:
        p, untangled = unfold(p, faces, template, used.any(0), angle=settings.unfold_angle)
    final = {
        "reprojection": e_rep,
        "laplacian": e_lap,
        **({"surface": e_srf} if surface_on else {}),
        **({"silhouette": e_sil} if outline_on else {}),
    }
    report = {
        "surface": settings.surface if surface_on else 0.0,
        "surface_weight": float(np.median(gamma)) if surface_on and gamma is not None else 0.0,
        "surface_weights": [round(float(g), 4) for g in gamma] if surface_on and gamma is not None else [],
        "sigma_tracks_px": sigma_t,
        "sigma_depth_px": sigma_d,
        "sigma_depth_views_px": (
            [None if not np.isfinite(x) else round(float(x), 4) for x in sigma_views] if sigma_views is not None else []
        ),
        "surface_scale": settings.surface_scale,
        "surface_degree": settings.surface_degree,
        "surface_shift": settings.surface_shift,
        "surface_untracked": settings.surface_untracked,
        "silhouette": settings.silhouette if outline_on else 0.0,
        "silhouette_margin": settings.silhouette_margin,
        "silhouette_pairs_outside": {"before": outside_before, "after": outside_after},
        "silhouette_vertices_covered": int(covered.sum()),
        "tangent_weight": t,
        "iterations": len(history),
        "termination": termination,
        "costs_initial": first or {},
        "costs_final": final,
        "surface_pairs": int(pairs),
        "surface_pairs_untracked": untracked_pairs,
        "surface_views": [int(i) for i in np.flatnonzero(views)] if views is not None else [],
        "depth_shift_views": [int(i) for i in np.flatnonzero(shift_views & views)]
        if shift_views is not None and views is not None
        else [],
        "depth_off_scale": {int(i): float(off_scale[i]) for i in np.flatnonzero(np.isfinite(off_scale))}
        if off_scale is not None
        else {},
        "depth_correction_max": float(
            np.max(np.abs(relative_scales(scale_offsets(correction, settings.surface_shift), views)[views]))
        )
        if correction is not None and views is not None and views.any()
        else 0.0,
        "depth_common_scale": 1.0 + float(np.median(scale_offsets(correction, settings.surface_shift)[views]))
        if correction is not None and views is not None and views.any()
        else None,
        "steps": history,
        "unfold": untangled,
        "seconds": time.perf_counter() - t0,
    }
    return p, report


def refinement_problems(
    before: np.ndarray,
    after: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    tracks: np.ndarray,
    used: np.ndarray,
    report: dict,
) -> list[str]:
    """Why the refined points must not be kept (one clause each), or [] (module doc)."""
    if not np.isfinite(after).all():
        return ["non-finite refined points"]
    out = []

    def rmse(q):
        px, z = project_views(q, intrinsic, extrinsic)
        s = np.sum((px - tracks) ** 2, axis=-1)[used & (z > 0)]
        return float(np.sqrt(np.mean(s))) if s.size else 0.0

    r0, r1 = rmse(before), rmse(after)
    if r1 > RMSE_LIMIT * r0 + 0.5:
        out.append(f"its reprojection RMSE rose from {r0:.2f} to {r1:.2f} px")

    def radius(q):
        return float(np.sqrt(np.mean(np.sum((q - q.mean(0)) ** 2, axis=1))))

    change = radius(after) / max(radius(before), 1e-300)
    if abs(change - 1.0) > SCALE_DRIFT:
        out.append(f"the mesh changed its size by {100 * (change - 1):+.0f} %")
    corr = report.get("depth_correction_max", 0.0)
    if corr > MAX_DEPTH_CORRECTION:
        out.append(f"a view's depth map is {100 * corr:.0f} % off the other views' scale")
    off = report.get("depth_off_scale", {})
    if off and len(off) >= len(report.get("surface_views", [])):
        worst = max(abs(x) for x in off.values())
        total = len(off) + len(report.get("surface_views", []))
        out.append(
            f"the depth maps of {len(off)} of {total} views are up to {100 * worst:.0f} % off the other views' scale"
        )
    return out
