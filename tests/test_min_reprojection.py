"""The min-reprojection rule (vggtface.min_reprojection) on candidates with known answers."""

import numpy as np

from vggtface.geometry import look_at, project_views
from vggtface.min_reprojection import min_reprojection_fusion


def scene(n=30, v=4, seed=0):
    rng = np.random.default_rng(seed)
    truth = rng.normal(size=(n, 3)) * 0.05
    ext = np.stack(
        [look_at(np.array([np.sin(a), 0.1, -np.cos(a)]) * 0.6, np.zeros(3)) for a in np.linspace(-0.8, 0.8, v)]
    )
    k = np.tile(np.array([[700.0, 0, 259], [0, 700.0, 259], [0, 0, 1]]), (v, 1, 1))
    tracks, _ = project_views(truth, k, ext)
    return truth, ext, k, tracks


def test_min_reprojection_picks_the_consistent_candidate():
    truth, ext, k, tracks = scene()
    v, n = len(ext), len(truth)
    rng = np.random.default_rng(5)
    cand = truth[None] + rng.normal(scale=0.004, size=(v, n, 3))
    best_view = rng.integers(0, v, size=n)
    cand[best_view, np.arange(n)] = truth
    vis = np.ones((v, n), bool)
    fused, seen = min_reprojection_fusion(cand, vis, tracks, k, ext)
    np.testing.assert_allclose(fused, truth, atol=1e-12)
    assert seen.all()


def test_min_reprojection_only_visible_candidates_unless_all():
    truth, ext, k, tracks = scene(n=5)
    cand = np.repeat(truth[None] + 0.01, len(ext), axis=0)
    cand[0] = truth  # the exact candidate sits in a view that does not see the vertices
    vis = np.ones((len(ext), 5), bool)
    vis[0] = False
    fused, _ = min_reprojection_fusion(cand, vis, tracks, k, ext, only_visible=True)
    np.testing.assert_allclose(fused, truth + 0.01)
    fused, _ = min_reprojection_fusion(cand, vis, tracks, k, ext, only_visible=False)
    np.testing.assert_allclose(fused, truth)


def _dense_min_reprojection(cand, vis, tracks, k, ext, only_visible):
    """The rule written out per vertex and candidate (the test's reference): the candidate
    X_ij with the least sum over the views k that see j of ||pi_k(X_ij) - q_kj||."""
    v, n, _ = cand.shape
    fused = np.empty((n, 3))
    for j in range(n):
        totals = []
        for i in range(v):
            if only_visible and not vis[i, j]:
                totals.append(np.inf)
                continue
            px, _ = project_views(cand[i, j][None].astype(np.float64), k, ext)
            totals.append(sum(float(np.linalg.norm(px[kk, 0] - tracks[kk, j])) for kk in range(v) if vis[kk, j]))
        fused[j] = cand[int(np.argmin(totals)), j]
    return fused


def test_min_reprojection_matches_the_dense_rule_in_any_chunking():
    truth, ext, k, tracks = scene(n=60, v=7, seed=3)
    rng = np.random.default_rng(11)
    cand = (truth[None] + rng.normal(scale=0.003, size=(7, 60, 3))).astype(np.float32)
    noisy = (tracks + rng.normal(scale=1.0, size=tracks.shape)).astype(np.float32)
    vis = rng.random((7, 60)) < 0.6
    vis[:, 0] = False  # seen by no view
    vis[:, 1] = False
    vis[4, 1] = True  # seen by one view
    for only_visible in (True, False):
        want = _dense_min_reprojection(cand, vis, noisy, k.astype(np.float32), ext.astype(np.float32), only_visible)
        for chunk in (1, 50, 1 << 18):  # one vertex per chunk, a few, all
            fused, seen = min_reprojection_fusion(
                cand,
                vis,
                noisy,
                k.astype(np.float32),
                ext.astype(np.float32),
                only_visible=only_visible,
                chunk_elements=chunk,
            )
            np.testing.assert_array_equal(fused, want)  # the same candidate chosen for every vertex
            np.testing.assert_array_equal(seen, vis.any(axis=0))
        if only_visible:  # the one seeing view's candidate is the only one in the running
            np.testing.assert_array_equal(fused[1], cand[4, 1])
