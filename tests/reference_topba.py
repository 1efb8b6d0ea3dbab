"""An independent reference of the TopBA objective for the tests: dense numpy + scipy least
squares on a tiny problem. It imports nothing of the product's solve code (no Laplacian,
projection, gate, alignment or weight of it), so a bug there cannot hide in both.

The objective (the definition in the README's solve section, with explicit parameters):

    E = 1/2 sum_{ij used} ||pi(f, c_i, R_i, t_i, p_j) - q_ij||^2 + 1/2 mu sum_j ||(L p)_j - b_j||^2

- pi: pinhole, x = R p + t (camera from world), pixel = f * x[:2] / x[2] + c (centres at +0.5,
  as the tracks); one focal f shared by all views (SIMPLE_PINHOLE, principal point fixed;
  refined or held).
- used tracks: visible, within ``gate`` px of the start's projection, of a vertex with at
  least two such tracks (here every view keeps enough tracks).
- L = I - D^-1 A (A the 0/1 vertex adjacency of the faces, D its degrees): p_j minus the mean
  of its 1-ring. ``template-delta``: b = L T', T' the template similarity-aligned (least
  squares, Umeyama) to the start points of the vertices with used tracks; ``uniform``: b = 0.
- mu = lam * s^2 * n_obs: s = median focal / median camera depth of the used tracks at the
  start, n_obs = used tracks per vertex (at least 1).
- gauge: view 0 fixed; of view 1's translation the coordinate of largest |baseline| (the
  translation of view 0 from view 1) is fixed.
All vertices are parameters (the ones without used tracks are held by the Laplacian alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (radians)."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-14:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def umbrella_laplacian(faces: np.ndarray, n: int) -> np.ndarray:
    """Dense L = I - D^-1 A of a triangle mesh (rows of isolated vertices zero)."""
    a = np.zeros((n, n))
    for f in np.asarray(faces):
        for u, v in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            a[u, v] = a[v, u] = 1.0
    deg = a.sum(1)
    out = np.zeros((n, n))
    for j in range(n):
        if deg[j] > 0:
            out[j] = -a[j] / deg[j]
            out[j, j] = 1.0
    return out


def similarity_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """src mapped by the least-squares similarity onto dst (Umeyama 1991), applied to all of src."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = np.trace(np.diag(sig) @ d) / (a * a).sum(1).mean()
    return lambda x: scale * (x - ms) @ rot.T + md


def project(
    points: np.ndarray, rot: np.ndarray, t: np.ndarray, f: float, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    cam = points @ rot.T + t
    return f * cam[:, :2] / cam[:, 2:3] + c, cam[:, 2]


@dataclass
class Reference:
    points: np.ndarray  # [N,3]
    extrinsic: np.ndarray  # [V,3,4]
    focal: float
    cost: float  # E at the optimum
    used: np.ndarray  # [V,N]
    mu: float
    energy: object  # E(points, extrinsic, focal) of this problem


def solve_reference(
    tracks: np.ndarray,
    visible: np.ndarray,
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    faces: np.ndarray,
    template: np.ndarray,
    lam: float,
    laplacian: str,
    gate: float,
    refine_focal: bool = True,
) -> Reference:
    """Minimise E (module doc) from the given start with scipy's least squares
    (``refine_focal`` False: the shared focal stays at the start's)."""
    from scipy.optimize import least_squares

    v, n = visible.shape
    c = intrinsic[:, :2, 2]
    f0 = float(np.median(0.5 * (intrinsic[:, 0, 0] + intrinsic[:, 1, 1])))
    rots0, ts0 = extrinsic[:, :, :3], extrinsic[:, :, 3]

    inl = visible.copy()
    depth0 = np.zeros((v, n))
    for i in range(v):
        px, z = project(points, rots0[i], ts0[i], 0.5 * (intrinsic[i, 0, 0] + intrinsic[i, 1, 1]), c[i])
        inl[i] &= (np.linalg.norm(px - tracks[i], axis=1) < gate) & (z > 0)
        depth0[i] = z
    used = inl & (inl.sum(0) >= 2)[None, :]
    lap = umbrella_laplacian(faces, n)
    if laplacian == "template-delta":
        has = used.any(0)
        target = lap @ similarity_fit(template[has], points[has])(template)
    else:
        target = np.zeros((n, 3))
    s = f0 / np.median(depth0[used])
    mu = lam * s * s * max(used.sum() / n, 1.0)

    base = ts0[0] - rots0[0] @ rots0[1].T @ ts0[1]
    fixed = int(np.argmax(np.abs(base)))  # of view 1's translation
    free1 = [k for k in range(3) if k != fixed]

    def unpack(x):
        k = 0
        rots, ts = rots0.copy(), ts0.copy()
        for i in range(1, v):
            rots[i] = rodrigues(x[k : k + 3]) @ rots0[i]
            k += 3
            if i == 1:
                ts[1, free1] = x[k : k + 2]
                k += 2
            else:
                ts[i] = x[k : k + 3]
                k += 3
        f = x[k] if refine_focal else f0
        pts = x[k + int(refine_focal) :].reshape(n, 3)
        return pts, rots, ts, f

    def residuals_of(pts, rots, ts, f):
        out = []
        for i in range(v):
            px, _ = project(pts, rots[i], ts[i], f, c[i])
            out.append((px - tracks[i])[used[i]].ravel())
        out.append(np.sqrt(mu) * (lap @ pts - target).ravel())
        return np.concatenate(out)

    x0 = [np.zeros(3), ts0[1, free1]]
    for i in range(2, v):
        x0 += [np.zeros(3), ts0[i]]
    x0 = np.concatenate(x0 + [[f0] if refine_focal else [], points.ravel()])
    ncam = len(x0) - 3 * n - int(refine_focal)  # rotation and translation unknowns of views 1..V-1
    first_point = ncam + int(refine_focal)
    lap_rows = np.sqrt(mu) * np.kron(lap, np.eye(3))

    def jacobian(x):
        """Points and focal analytically, the camera unknowns by central differences."""
        pts, rots, ts, f = unpack(x)
        m = int(used.sum()) * 2
        jac = np.zeros((m + 3 * n, len(x)))
        row = 0
        for i in range(v):
            idx = np.flatnonzero(used[i])
            cam = pts[idx] @ rots[i].T + ts[i]
            z = cam[:, 2]
            d = np.zeros((len(idx), 2, 3))  # d pixel / d camera coordinates
            d[:, 0, 0] = d[:, 1, 1] = f / z
            d[:, :, 2] = -f * cam[:, :2] / z[:, None] ** 2
            dp = d @ rots[i]  # d pixel / d point
            for k, j in enumerate(idx):
                jac[row + 2 * k : row + 2 * k + 2, first_point + 3 * j : first_point + 3 + 3 * j] = dp[k]
            if refine_focal:
                jac[row : row + 2 * len(idx), ncam] = (cam[:, :2] / z[:, None]).ravel()
            row += 2 * len(idx)
        jac[m:, first_point:] = lap_rows
        for k in range(ncam):
            h = 1e-7
            xp, xm = x.copy(), x.copy()
            xp[k] += h
            xm[k] -= h
            jac[:m, k] = (residuals_of(*unpack(xp))[:m] - residuals_of(*unpack(xm))[:m]) / (2 * h)
        return jac

    sol = least_squares(
        lambda x: residuals_of(*unpack(x)),
        x0,
        jac=jacobian,
        method="lm",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=2000,
    )
    pts, rots, ts, f = unpack(sol.x)

    def energy(p, ext, focal):
        r = residuals_of(np.asarray(p, float), ext[:, :, :3], ext[:, :, 3], float(focal))
        return 0.5 * float(r @ r)

    ext = np.concatenate([rots, ts[:, :, None]], axis=2)
    return Reference(pts, ext, f, energy(pts, ext, f), used, mu, energy)


def dome_problem(seed: int = 0, rows: int = 7, cols: int = 7, views: int = 4):
    """A small triangulated dome (about 12 x 12 cm, 0.5 m from the cameras), ``views`` cameras around
    it, tracks with 0.5 px noise, a few vertices seen by one view or none, a start with noise on
    points, cameras and focal, and a template of a slightly different shape in another frame.

    Returns a dict of arrays in the layout of the solve stage's inputs (float64)."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(-0.06, 0.06, cols), np.linspace(-0.06, 0.06, rows))
    xs = xs + 0.5 * (0.12 / (cols - 1)) * (np.arange(rows)[:, None] % 2)  # staggered rows: a hexagonal lattice
    z = -0.04 * (1 - (xs**2 + ys**2) / 0.0072)
    truth = np.stack([xs.ravel(), ys.ravel(), z.ravel()], 1)
    faces = []
    for r in range(rows - 1):
        for q in range(cols - 1):
            a, b, c2, d = r * cols + q, r * cols + q + 1, (r + 1) * cols + q, (r + 1) * cols + q + 1
            faces += [[a, b, d], [a, d, c2]] if r % 2 else [[a, b, c2], [b, d, c2]]
    faces = np.array(faces)
    n = len(truth)
    f, size = 900.0, 518
    k = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    ext = []
    for i in range(views):
        ang = np.radians(-30 + 60 * i / max(views - 1, 1))
        rot = rodrigues(np.array([0.1 * (i % 2), ang, 0.0]))
        ext.append(np.concatenate([rot, np.array([[0.0], [0.0], [0.5]])], 1))
    ext = np.array(ext)
    tracks = np.zeros((views, n, 2))
    for i in range(views):
        tracks[i] = project(truth, ext[i, :, :3], ext[i, :, 3], f, k[:2, 2])[0] + rng.normal(0, 0.5, (n, 2))
    visible = np.ones((views, n), bool)
    one_view = rng.choice(n, 6, replace=False)
    visible[1:, one_view[:3]] = False  # seen by view 0 only
    visible[:, one_view[3:]] = False  # seen by none
    # the problem lives in the frame of view 0 (world = view 0), as the solvers expect
    world = np.vstack([ext[0], [0, 0, 0, 1]])
    inv = np.linalg.inv(world)
    ext_w = np.array([(np.vstack([e, [0, 0, 0, 1]]) @ inv)[:3] for e in ext])
    truth_w = truth @ ext[0, :, :3].T + ext[0, :, 3]
    start_pts = truth_w + rng.normal(0, 0.002, (n, 3))
    start_ext = ext_w.copy()
    for i in range(1, views):
        start_ext[i, :, :3] = rodrigues(rng.normal(0, 0.004, 3)) @ ext_w[i, :, :3]
        start_ext[i, :, 3] += rng.normal(0, 0.004, 3)
    start_k = np.tile(k, (views, 1, 1))
    start_k[:, 0, 0] = start_k[:, 1, 1] = f * 1.01
    bent = truth.copy()
    bent[:, 2] *= 1.15  # the template is not the subject
    template = 0.8 * bent @ rodrigues(np.array([0.2, -0.1, 0.3])).T + np.array([0.3, -0.1, 0.2])
    return {
        "truth": truth_w,
        "tracks": tracks,
        "visible": visible,
        "points": start_pts,
        "extrinsic": start_ext,
        "intrinsic": start_k,
        "faces": faces,
        "template": template,
        "image_size": (size, size),
    }
