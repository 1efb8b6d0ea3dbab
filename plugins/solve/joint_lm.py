"""solve=joint-lm: an independent numpy/scipy trust-region (dogleg or Levenberg-Marquardt) solver of the TopBA
objective.

Same objective, gate, gauge and camera model as ceres-topba (objective.py), different code: the
Jacobian is assembled analytically and vectorised (pinhole projection, left-multiplied
rotation increments R <- exp([w]x) R), the normal equations H = J^T J are assembled from
per-observation blocks plus the constant Laplacian block mu (L^T L) (x) I3. Each linearisation
gives one Gauss-Newton step (H + 1e-8 D) dx = -g (D = diag H), solved by conjugate gradients
preconditioned with a sparse LU (SuperLU through scipy) of the Laplacian block and the exact
camera Schur complement of the block diagonal, and the Cauchy step; a dogleg trust region in
the D-scaled norm blends them (radius: half the step on a rejected or poor step, up to 3x
the step on a good one), so a rejected step costs no new solve (``trust_region=
levenberg-marquardt``: damped steps (H + D / radius) dx = -g instead). Robust losses use iteratively reweighted
residuals (the weights
rho'(s)), which has the same stationary points. It is a user-selectable solver and the test
oracle of ceres-topba.
"""

from __future__ import annotations


import numpy as np

from vggtface.geometry import rotation_from_vector, skew

from .base import SolverPlugin
from .cameras import focal_of, start_intrinsics
from .objective import Objective
from .params import TopBAParams, TrustRegionParams
from .problem import SolveProblem
from . import robust_loss
from .rounds import solve_topba_rounds
from .solution import Solution
from .threads import blas_threads


class JointLMParams(TopBAParams, TrustRegionParams):
    """The TopBA objective's parameters and the trust-region strategy."""


class _Layout:
    """Free camera parameters. Each view has 7 local parameters (rotation increment 3,
    translation 3, focal 1); G [7V, n_cam] maps local to free columns (gauge and fixed ones
    map to nothing, a shared focal sums over the views)."""

    def __init__(self, obj: Objective):
        v = len(obj.active)
        a, b, dim = obj.gauge
        col = 0
        rows = []
        for i in np.flatnonzero(obj.active):
            if i == a:
                continue
            for k in range(3):
                rows.append((7 * i + k, col))
                col += 1
            for d in range(3):
                if i == b and d == dim:
                    continue
                rows.append((7 * i + 3 + d, col))
                col += 1
        if obj.refine_focal:
            if obj.shared_intrinsics:
                for i in np.flatnonzero(obj.active):
                    rows.append((7 * i + 6, col))
                col += 1
            else:
                for i in np.flatnonzero(obj.active):
                    rows.append((7 * i + 6, col))
                    col += 1
        self.n_cam = col
        gm = np.zeros((7 * v, col))
        for r, c in rows:
            gm[r, c] = 1.0
        self.g = gm


class _State:
    def __init__(self, points, rot, trans, focal, pp):
        self.points = points
        self.rot = rot
        self.trans = trans
        self.focal = focal
        self.pp = pp

    def copy(self) -> "_State":
        return _State(self.points.copy(), self.rot.copy(), self.trans.copy(), self.focal.copy(), self.pp.copy())

    def extrinsic(self) -> np.ndarray:
        return np.concatenate([self.rot, self.trans[:, :, None]], axis=2)

    def intrinsic(self) -> np.ndarray:
        k = np.zeros((len(self.focal), 3, 3))
        k[:, 0, 0] = k[:, 1, 1] = self.focal
        k[:, :2, 2] = self.pp
        k[:, 2, 2] = 1.0
        return k


class _System:
    """The damped normal equations of one LM iteration, solved by preconditioned CG.

    H = [[C, B^T], [B, A]] (cameras first); A = blockdiag(D) + mu (L^T L) (x) I3 (+ damping).
    Preconditioner: the same matrix with A replaced by its 3x3 block diagonal, applied exactly
    through the Schur complement on the cameras (dense, small). Without a Laplacian it is H.
    """

    def __init__(self, c, b, d, k3, damp_c, damp_p, free, lap_scalar=None):
        import scipy.linalg as la

        self.c = c + np.diag(damp_c)
        self.b = b  # [3N, n_cam]
        n = d.shape[0]
        self.k3 = k3  # sparse [3N,3N] or None
        dd = d.copy()
        if k3 is not None:
            kd = k3.diagonal().reshape(n, 3)  # isotropic blocks: (L^T L)_jj I3
            dd[:, [0, 1, 2], [0, 1, 2]] += kd
        dd[:, [0, 1, 2], [0, 1, 2]] += damp_p.reshape(n, 3)
        dd[~free] = np.eye(3)
        self.free = np.repeat(free, 3)
        self.b = np.asfortranarray(np.where(self.free[:, None], b, 0.0))  # column-major: faster B x and B^T x
        self.damp_p = damp_p
        self.d = d
        self.dinv = np.linalg.inv(dd)  # [N,3,3]
        y = np.einsum("nab,nbc->nac", self.dinv, self.b.reshape(n, 3, -1)).reshape(3 * n, -1)
        self.y = y
        s = self.c - self.b.T @ y
        self.s_chol = la.cho_factor(s) if s.size else None
        self.lu = None
        if k3 is not None and lap_scalar is not None:
            # the point block with the Laplacian coupling kept: (mean of D's diagonal + damping)
            # per vertex + mu L^T L, one scalar system for x, y and z (sparse LU, symmetric mode)
            import scipy.sparse as sp
            from scipy.sparse.linalg import splu

            dbar = (np.trace(d, axis1=1, axis2=2) + damp_p.reshape(n, 3).sum(1)) / 3.0
            a = (lap_scalar + sp.diags(np.maximum(dbar, 1e-12))).tocsc()
            self.lu = splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})

    def matvec(self, xc, xp):
        n = self.d.shape[0]
        ap = np.einsum("nab,nb->na", self.d, xp.reshape(n, 3)).reshape(-1) + self.damp_p * xp
        if self.k3 is not None:
            ap = ap + self.k3 @ xp
        ap = np.where(self.free, ap, xp)
        return self.c @ xc + self.b.T @ xp, self.b @ xc + ap

    def _atilde(self, v):
        n = self.d.shape[0]
        return self.lu.solve(v.reshape(n, 3)).reshape(-1)

    def precondition(self, rc, rp):
        import scipy.linalg as la

        n = self.d.shape[0]
        if self.lu is not None and self.s_chol is not None:
            # symmetric block factorisation with A ~ A_tilde and the Schur complement of the
            # block-diagonal A: P^-1 = L^-T diag(S~^-1, A~^-1) L^-1
            zp = self._atilde(rp)
            xc = la.cho_solve(self.s_chol, rc - self.b.T @ zp)
            return xc, zp - self._atilde(self.b @ xc)
        dr = np.einsum("nab,nb->na", self.dinv, rp.reshape(n, 3)).reshape(-1)
        if self.s_chol is not None:
            xc = la.cho_solve(self.s_chol, rc - self.y.T @ rp)
        else:
            xc = rc[:0]
        return xc, dr - self.y @ xc

    def solve(self, gc, gp, rtol: float = 1e-12, max_iter: int = 1000):
        """x = -H^-1 g by PCG; returns (xc, xp, iterations)."""
        bc, bp = -gc, -np.where(self.free, gp, 0.0)
        xc, xp = self.precondition(bc, bp)
        if self.k3 is None:
            return xc, xp, 1
        hc, hp = self.matvec(xc, xp)
        rc, rp = bc - hc, bp - hp
        zc, zp = self.precondition(rc, rp)
        pc, pp = zc.copy(), zp.copy()
        rz = rc @ zc + rp @ zp
        bnorm = np.sqrt(bc @ bc + bp @ bp) + 1e-300
        it = 0
        for it in range(1, max_iter + 1):
            if np.sqrt(rc @ rc + rp @ rp) <= rtol * bnorm:
                break
            qc, qp = self.matvec(pc, pp)
            pq = pc @ qc + pp @ qp
            if pq <= 0:
                break
            alpha = rz / pq
            xc += alpha * pc
            xp += alpha * pp
            rc -= alpha * qc
            rp -= alpha * qp
            zc, zp = self.precondition(rc, rp)
            rz_new = rc @ zc + rp @ zp
            beta = rz_new / rz
            rz = rz_new
            pc = zc + beta * pc
            pp = zp + beta * pp
        return xc, xp, it


class JointLMSolver:
    """Dogleg or Levenberg-Marquardt trust-region minimisation of one Objective (see the module doc)."""

    def __init__(self, obj: Objective, max_iterations: int = 100, tolerance: float = 1e-10, trust_region: str = "auto"):
        import scipy.sparse as sp

        trust_region = "dogleg" if trust_region == "auto" else trust_region  # its linear solver factorises
        if trust_region not in ("dogleg", "levenberg-marquardt"):
            raise ValueError(f"unknown trust region strategy {trust_region!r}")
        self.trust_region = trust_region
        self.obj = obj
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.mask = obj.used.astype(np.float64)
        v, n = obj.used.shape
        self.lay = _Layout(obj)
        if obj.lap is not None and obj.mu > 0:
            lap3 = sp.kron(obj.lap, sp.identity(3), format="csr")
            self.lap3 = lap3
            self.k3 = (obj.mu * (lap3.T @ lap3)).tocsr()
            self.k_scalar = (obj.mu * (obj.lap.T @ obj.lap)).tocsc()
            self.free = np.ones(n, bool)
        else:
            self.lap3 = None
            self.k3 = None
            self.k_scalar = None
            self.free = obj.used.any(0)
        self.groups = obj.prior_groups() if (obj.focal_prior > 0 and obj.refine_focal) else []
        self.linear_iterations = 0

    def _residuals(self, st: _State):
        x = np.einsum("vij,nj->vni", st.rot, st.points) + st.trans[:, None, :]
        z = x[..., 2]
        zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
        uv = x[..., :2] / zs[..., None]
        res = st.focal[:, None, None] * uv + st.pp[:, None, :] - self.obj.tracks
        return res, x, zs, uv

    def _reproj_cost(self, res, z):
        s = np.sum(res * res, axis=-1)
        s = np.where(self.obj.used, np.where(z > 0, s, np.inf), 0.0)
        return s, 0.5 * float(robust_loss.rho(s, self.obj.loss, self.obj.loss_scale)[self.obj.used].sum())

    def _other_cost(self, st: _State) -> float:
        c = 0.0
        if self.lap3 is not None:
            rl = self.obj.lap @ st.points - self.obj.target
            c += 0.5 * self.obj.mu * float(np.sum(rl * rl))
        for g in self.groups:
            f0, sigma = self.obj.prior_sigma(g)
            c += 0.5 * ((st.focal[g[0]] - f0) / sigma) ** 2
        return c

    def cost(self, st: _State) -> float:
        res, _, z, _ = self._residuals(st)
        return self._reproj_cost(res, z)[1] + self._other_cost(st)

    def linearise(self, st: _State):
        """(C [nc,nc], B [3N,nc], D [N,3,3], gc [nc], gp [3N], cost) at ``st``."""
        obj, lay = self.obj, self.lay
        v, n = obj.used.shape
        res, x, z, uv = self._residuals(st)
        s, cost = self._reproj_cost(res, z)
        w = np.sqrt(robust_loss.rho_prime(s, obj.loss, obj.loss_scale)) * self.mask  # [V,N]
        f = st.focal[:, None]
        a = np.zeros((v, n, 2, 3))
        a[..., 0, 0] = a[..., 1, 1] = f / z
        a[..., 0, 2] = -f * uv[..., 0] / z
        a[..., 1, 2] = -f * uv[..., 1] / z
        a *= w[..., None, None]
        rp = x - st.trans[:, None, :]
        jc = np.empty((v, n, 2, 7))
        jc[..., :3] = -(a @ skew(rp))
        jc[..., 3:6] = a
        jc[..., 6] = uv * w[..., None]
        jp = a @ st.rot[:, None]
        rw = res * w[..., None]
        jc_flat = jc.reshape(v, -1, 7)
        c_loc = np.transpose(jc_flat, (0, 2, 1)) @ jc_flat  # [V,7,7]
        cbd = np.zeros((7 * v, 7 * v))
        for i in range(v):
            cbd[7 * i : 7 * i + 7, 7 * i : 7 * i + 7] = c_loc[i]
        c = lay.g.T @ cbd @ lay.g
        b4 = np.ascontiguousarray((np.swapaxes(jp, 2, 3) @ jc).transpose(1, 2, 0, 3)).reshape(3 * n, 7 * v)
        b = b4 @ lay.g
        d = np.einsum("vnra,vnrb->nab", jp, jp)
        gc = lay.g.T @ np.einsum("vnra,vnr->va", jc, rw).reshape(-1)
        gp = np.einsum("vnra,vnr->na", jp, rw).reshape(-1)
        if self.lap3 is not None:
            rl = obj.lap @ st.points - obj.target
            cost += 0.5 * obj.mu * float(np.sum(rl * rl))
            gp = gp + obj.mu * (self.lap3.T @ rl.reshape(-1))
        for grp in self.groups:
            f0, sigma = obj.prior_sigma(grp)
            rr = (st.focal[grp[0]] - f0) / sigma
            cost += 0.5 * rr * rr
            col = np.flatnonzero(lay.g[7 * grp[0] + 6])
            if col.size:
                gc[col[0]] += rr / sigma
                c[col[0], col[0]] += 1.0 / sigma**2
        return c, b, d, gc, gp, cost

    def step(self, st: _State, xc: np.ndarray, xp: np.ndarray) -> _State:
        lay = self.lay
        v = len(st.focal)
        loc = (lay.g @ xc).reshape(v, 7) if lay.n_cam else np.zeros((v, 7))
        out = st.copy()
        out.rot = rotation_from_vector(loc[:, :3]) @ st.rot
        out.trans = st.trans + loc[:, 3:6]
        out.focal = st.focal + loc[:, 6]
        out.points = st.points + np.where(self.free[:, None], xp.reshape(-1, 3), 0.0)
        return out

    def solve(self, st: _State) -> tuple[_State, dict]:
        """Minimise from ``st`` with the chosen trust-region strategy; (state, info)."""
        if self.trust_region == "levenberg-marquardt":
            return self._solve_lm(st)
        return self._solve_dogleg(st)

    def _solve_dogleg(self, st: _State) -> tuple[_State, dict]:
        """Dogleg trust region in the Jacobi-scaled norm ||x||_D = sqrt(sum diag(H) x^2): per
        linearisation one Gauss-Newton step (PCG, damping diag(H) * 1e-8) and the Cauchy step;
        a rejected step shrinks the region and blends the two again without a new solve."""
        c, b, d, gc, gp, cost = self.linearise(st)
        iterations, successful = 0, 0
        termination = "NO_CONVERGENCE: maximum iterations reached"
        free3 = np.repeat(self.free, 3)
        delta = None
        cache = None
        for iterations in range(1, self.max_iterations + 1):
            if cache is None:
                gpf = np.where(free3, gp, 0.0)
                gmax = max(np.max(np.abs(gc)) if gc.size else 0.0, np.max(np.abs(gpf)))
                if gmax <= 1e-12:
                    termination = "CONVERGENCE: gradient tolerance reached"
                    break
                cache = self._steps(c, b, d, gc, gpf)
                if delta is None:
                    delta = cache["gn_norm"]
            xc, xp, hc, hp = self._dogleg(cache, delta)
            step_norm = np.sqrt(np.sum(cache["dc"] * xc * xc) + np.sum(cache["dp"] * xp * xp))
            if self._negligible(st, xc, xp):
                termination = "CONVERGENCE: parameter tolerance reached"
                break
            cand, new_cost, rho = self._trial(st, cost, gc, cache["gpf"], xc, xp, hc, hp)
            if rho > 1e-3:
                successful += 1
                rel = (cost - new_cost) / max(cost, 1e-300)
                st = cand
                if rho < 0.25:
                    delta = 0.5 * min(delta, step_norm)
                elif rho > 0.75:
                    delta = max(delta, 3.0 * step_norm)
                c, b, d, gc, gp, cost = self.linearise(st)
                cache = None
                if rel <= self.tolerance:
                    termination = f"CONVERGENCE: |cost_change|/cost {rel:.3e} <= {self.tolerance:.1e}"
                    break
            else:
                delta = 0.5 * min(delta, step_norm)  # a region still holding the rejected step would repeat it
                if delta < 1e-32:
                    termination = "CONVERGENCE: trust region radius too small"
                    break
        return st, self._info(iterations, successful, termination)

    def _solve_lm(self, st: _State) -> tuple[_State, dict]:
        """Levenberg-Marquardt: each damped step (H + D / radius) dx = -g (D = diag H, Ceres'
        rule), a rejected step costs a new solve."""
        radius, decrease = 1e8, 2.0  # start near Gauss-Newton (as ceres-topba does)
        c, b, d, gc, gp, cost = self.linearise(st)
        n = d.shape[0]
        iterations, successful = 0, 0
        termination = "NO_CONVERGENCE: maximum iterations reached"
        free3 = np.repeat(self.free, 3)
        for iterations in range(1, self.max_iterations + 1):
            gmax = max(np.max(np.abs(gc)) if gc.size else 0.0, np.max(np.abs(np.where(free3, gp, 0.0))))
            if gmax <= 1e-12:
                termination = "CONVERGENCE: gradient tolerance reached"
                break
            diag_c = np.clip(np.diag(c), 1e-6, 1e32)
            hp_diag = d[:, [0, 1, 2], [0, 1, 2]].reshape(-1) + (self.k3.diagonal() if self.k3 is not None else 0.0)
            diag_p = np.clip(hp_diag, 1e-6, 1e32)
            system = _System(c, b, d, self.k3, diag_c / radius, diag_p / radius, self.free, self.k_scalar)
            # near-exact steps: a looser forcing term costs more LM iterations than it saves
            xc, xp, lin_it = system.solve(gc, gp, rtol=1e-7)
            self.linear_iterations += lin_it
            # model decrease with the undamped H
            undamped = _System.__new__(_System)
            undamped.c, undamped.b, undamped.d, undamped.k3 = c, system.b, d, self.k3
            undamped.damp_p, undamped.free = np.zeros(3 * n), system.free
            hc, hp = undamped.matvec(xc, xp)
            if self._negligible(st, xc, xp):
                termination = "CONVERGENCE: parameter tolerance reached"
                break
            cand, new_cost, rho = self._trial(st, cost, gc, np.where(system.free, gp, 0.0), xc, xp, hc, hp)
            if rho > 1e-3:
                successful += 1
                rel = (cost - new_cost) / max(cost, 1e-300)
                st = cand
                radius = min(radius / max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e16)
                decrease = 2.0
                c, b, d, gc, gp, cost = self.linearise(st)
                if rel <= self.tolerance:
                    termination = f"CONVERGENCE: |cost_change|/cost {rel:.3e} <= {self.tolerance:.1e}"
                    break
            else:
                radius /= decrease
                decrease *= 2.0
                if radius < 1e-32:
                    termination = "CONVERGENCE: trust region radius too small"
                    break
        return st, self._info(iterations, successful, termination)

    def _negligible(self, st: _State, xc: np.ndarray, xp: np.ndarray) -> bool:
        """The step is below the parameter tolerance (1e-12 relative to the points)."""
        return bool(np.sqrt(xc @ xc + xp @ xp) <= 1e-12 * (np.sqrt(np.sum(st.points**2)) + 1e-12))

    def _trial(self, st: _State, cost: float, gc, gpf, xc, xp, hc, hp) -> tuple[_State, float, float]:
        """(candidate state, its cost, gain ratio rho against the quadratic model) of a step
        (xc, xp) whose H-products are (hc, hp); rho = -1 where the cost is not finite."""
        model = -(gc @ xc + gpf @ xp + 0.5 * (xc @ hc + xp @ hp))
        cand = self.step(st, xc, xp)
        new_cost = self.cost(cand)
        rho = (cost - new_cost) / model if model > 0 else -1.0
        return cand, new_cost, (rho if np.isfinite(new_cost) else -1.0)

    def _info(self, iterations: int, successful: int, termination: str) -> dict:
        return {
            "iterations": iterations,
            "successful_steps": successful,
            "linear_iterations": self.linear_iterations,
            "termination": termination,
        }

    def _steps(self, c, b, d, gc, gpf) -> dict:
        """The Gauss-Newton and Cauchy steps of one linearisation, their H-products and norms."""
        n = d.shape[0]
        dc = np.clip(np.diag(c), 1e-6, 1e32)
        hp_diag = d[:, [0, 1, 2], [0, 1, 2]].reshape(-1) + (self.k3.diagonal() if self.k3 is not None else 0.0)
        dp = np.where(np.repeat(self.free, 3), np.clip(hp_diag, 1e-6, 1e32), 1.0)
        system = _System(c, b, d, self.k3, dc * 1e-8, dp * 1e-8, self.free, self.k_scalar)
        # forcing term 1e-5: on the bench the same steps and optimum as 1e-7 with 18 % fewer CG
        # iterations; 1e-4 costs more trust-region iterations than it saves
        gn_c, gn_p, lin_it = system.solve(gc, gpf, rtol=1e-5)
        self.linear_iterations += lin_it
        undamped = _System.__new__(_System)
        undamped.c, undamped.b, undamped.d, undamped.k3 = c, system.b, d, self.k3
        undamped.damp_p, undamped.free = np.zeros(3 * n), system.free
        h_gn = undamped.matvec(gn_c, gn_p)
        # Cauchy point along the scaled steepest descent -D^-1 g
        sc, sp_ = -gc / dc, -gpf / dp
        h_s = undamped.matvec(sc, sp_)
        curv = sc @ h_s[0] + sp_ @ h_s[1]
        alpha = -(gc @ sc + gpf @ sp_) / curv if curv > 0 else 1.0
        cauchy = (alpha * sc, alpha * sp_)
        h_cauchy = (alpha * h_s[0], alpha * h_s[1])

        def norm(xc, xp):
            return float(np.sqrt(np.sum(dc * xc * xc) + np.sum(dp * xp * xp)))

        return {
            "dc": dc,
            "dp": dp,
            "gpf": gpf,
            "gn": (gn_c, gn_p),
            "h_gn": h_gn,
            "gn_norm": norm(gn_c, gn_p),
            "cauchy": cauchy,
            "h_cauchy": h_cauchy,
            "cauchy_norm": norm(*cauchy),
        }

    @staticmethod
    def _dogleg(cache: dict, delta: float):
        """(xc, xp, H xc-part, H xp-part) of the dogleg step for radius ``delta``."""
        (gc_, gp_), (hgc, hgp) = cache["gn"], cache["h_gn"]
        (cc, cp), (hcc, hcp) = cache["cauchy"], cache["h_cauchy"]
        if cache["gn_norm"] <= delta:
            return gc_, gp_, hgc, hgp
        if cache["cauchy_norm"] >= delta:
            f = delta / cache["cauchy_norm"]
            return f * cc, f * cp, f * hcc, f * hcp
        # ||c + t (g - c)||_D = delta, t in (0, 1)
        dc, dp = cache["dc"], cache["dp"]
        ec, ep = gc_ - cc, gp_ - cp
        a = np.sum(dc * ec * ec) + np.sum(dp * ep * ep)
        bb = 2.0 * (np.sum(dc * cc * ec) + np.sum(dp * cp * ep))
        cq = cache["cauchy_norm"] ** 2 - delta * delta
        t = (-bb + np.sqrt(max(bb * bb - 4.0 * a * cq, 0.0))) / (2.0 * a)
        return cc + t * ec, cp + t * ep, hcc + t * (hgc - hcc), hcp + t * (hgp - hcp)


def lm_backend(max_iterations: int, tolerance: float, trust_region: str = "auto"):
    """A rounds backend running JointLMSolver on the round's objective."""

    def solve(obj: Objective, pts, ext, intr):
        k0 = start_intrinsics(intr, obj.active, obj.shared_intrinsics)
        st = _State(
            pts.astype(np.float64).copy(), ext[:, :, :3].copy(), ext[:, :, 3].copy(), focal_of(k0), k0[:, :2, 2].copy()
        )
        solver = JointLMSolver(obj, max_iterations, tolerance, trust_region)
        with blas_threads(1):
            st, info = solver.solve(st)
        e, k = st.extrinsic(), st.intrinsic()
        # inactive views keep their start camera (shared intrinsics: everyone gets the shared K)
        if not obj.shared_intrinsics:
            k[~obj.active] = intr[~obj.active]
        e[~obj.active] = ext[~obj.active]
        return st.points, e, k, info

    return solve


def joint_lm(problem: SolveProblem, params: JointLMParams) -> Solution:
    """Minimise the TopBA objective with the numpy/scipy trust-region solver (see the module doc)."""
    return solve_topba_rounds(
        problem, params, "joint-lm", lm_backend(params.max_iterations, params.tolerance, params.trust_region)
    )


class JointLM(SolverPlugin):
    """TopBA objective minimised by an independent numpy/scipy trust-region solver (dogleg or Levenberg-Marquardt)."""

    name = "joint-lm"
    version = "19"  # raised whenever the same inputs solve to other points (the cache key; history: git log)
    Params = JointLMParams
    summary = (
        "TopBA objective by a numpy/scipy sparse trust-region solver, dogleg or Levenberg-Marquardt "
        "(independent of Ceres)"
    )

    def solve(self, problem: SolveProblem, params: JointLMParams) -> Solution:
        return joint_lm(problem, params)


__all__ = ["JointLM", "JointLMParams", "joint_lm", "JointLMSolver"]
