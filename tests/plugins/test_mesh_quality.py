"""The mesh quality report (plugins/mesh/quality.py): clean, folded, non-manifold, crumpled."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface.demo import load_template_arrays
from vggtface.plugins.mesh.quality import quality_report, quality_warnings


@pytest.fixture(scope="module")
def template():
    a = load_template_arrays({"plugin": "procedural", "spacing": 0.01})
    return a["vertices"].astype(np.float64), a["faces"].astype(np.int64)


def test_the_template_against_itself_is_clean(template):
    v, f = template
    q = quality_report(v * 2.0 + 0.3, f, v)  # a similarity changes nothing
    assert q["self_intersecting_faces"] == q["flipped_faces"] == q["degenerate_faces"] == 0
    assert q["non_manifold_edges"] == q["non_manifold_vertices"] == 0 and q["components"] == 1
    assert q["area_ratio"] == pytest.approx(1.0, abs=1e-6) and q["volume_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert quality_warnings(q) == []


def test_a_fold_is_found_and_named(template):
    v, f = template
    # drag a central vertex across its ring, past a neighbour and a little under the surface: the
    # faces on the far side turn over and cut through the faces beyond them
    centre = np.argmin(np.linalg.norm(v - v.mean(0), axis=1))
    ring = np.flatnonzero((f == centre).any(1))
    nb = [int(x) for x in f[ring].ravel() if x != centre][0]
    n = np.cross(v[f[ring, 1]] - v[f[ring, 0]], v[f[ring, 2]] - v[f[ring, 0]]).sum(0)
    n /= np.linalg.norm(n)
    bad = v.copy()
    step = v[nb] - v[centre]
    bad[centre] = v[centre] + 4.0 * step - 0.05 * np.linalg.norm(step) * n
    q = quality_report(bad, f, v)
    assert q["flipped_faces"] >= 2 and set(q["listed"]["flipped"]) <= set(ring.tolist())
    assert q["self_intersecting_faces"] > 0
    assert any("folds" in w for w in quality_warnings(q))


def test_a_few_slivers_turned_over_are_listed_but_not_warned_about(template):
    v, f = template
    bad = v.copy()
    inner = np.argsort(np.linalg.norm(v[f].mean(1) - v.mean(0), axis=1))[:600]
    for k in inner[::200][:3]:  # three faces far apart, each vertex i pushed just across its opposite edge
        i, j, m = f[k]
        foot = bad[j] + np.dot(bad[i] - bad[j], bad[m] - bad[j]) / np.dot(bad[m] - bad[j], bad[m] - bad[j]) * (
            bad[m] - bad[j]
        )
        bad[i] = foot - 0.1 * (bad[i] - foot)
    q = quality_report(bad, f, v)
    assert q["flipped_faces"] >= 3 and q["flipped_area_percent"] < 0.1 and q["largest_flipped_face"] < 0.5
    assert not any("folds" in w for w in quality_warnings(q))


def test_a_collapsed_face_is_listed_and_warned_about_with_what_to_try(template):
    v, f = template
    bad = v.copy()
    k = int(np.argmin(np.linalg.norm(v[f].mean(1) - v.mean(0), axis=1)))
    i, j, m = f[k]
    bad[i] = bad[j] + 0.5 * (bad[m] - bad[j]) + 1e-4 * (bad[i] - bad[j])  # onto its opposite edge: a sliver
    q = quality_report(bad, f, v)
    assert k in q["listed"]["degenerate"] and q["degenerate_faces"] >= 1
    warned = [w for w in quality_warnings(q) if "degenerate" in w]
    assert len(warned) == 1 and f"{q['degenerate_faces']} faces" in warned[0] and "solve.lam" in warned[0]


def test_non_manifold_edges_and_stretch(template):
    v, f = template
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    a, b = uniq[np.flatnonzero(counts == 2)[0]]  # an inner edge
    extra = np.vstack([v, 0.5 * (v[a] + v[b]) + 0.01])
    f2 = np.vstack([f, [[a, b, len(v)]]])  # a third face on it
    q = quality_report(extra, f2, extra)
    assert q["non_manifold_edges"] >= 1 and any("non-manifold" in w for w in quality_warnings(q))
    # crumpled: noise of half an edge per vertex; the area grows by far more than any scale
    edge = np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1))
    q = quality_report(v + np.random.default_rng(0).normal(0, 0.5 * edge, v.shape), f, v)
    assert q["area_ratio"] > 1.5 and q["flipped_faces"] > 0 and any("crumpled" in w for w in quality_warnings(q))
