"""fusion=mean and fusion=min-reprojection (its rule: tests/test_min_reprojection.py) on candidates
with known answers."""

import numpy as np

from vggtface.plugins.fusion.fusion import mean_fusion


def test_mean_is_visibility_weighted():
    cand = np.zeros((3, 2, 3))
    cand[0, :, 0] = 1.0
    cand[1, :, 0] = 2.0
    cand[2, :, 0] = 100.0
    vis = np.array([[1, 1], [1, 0], [0, 0]], bool)
    fused, seen = mean_fusion(cand, vis)
    np.testing.assert_allclose(fused[:, 0], [1.5, 1.0])
    np.testing.assert_array_equal(seen, [True, True])


def test_plugin_needs_three_seen_vertices_and_fills_the_rest_from_the_template():
    import pytest

    from vggtface.plugin import UserError
    from vggtface.plugins.fusion.fusion import MeanFusion

    template = np.random.default_rng(2).normal(size=(6, 3))
    placed = 2.0 * template + np.array([0.1, 0.2, 0.3])  # the subject: the template scaled and moved
    visible = np.zeros((2, 6), bool)
    visible[0, :2] = True  # two vertices seen: too few to place the template
    cand = np.repeat(placed[None], 2, axis=0)
    inputs = {"template": {"vertices": template}, "tracks": {"points": cand, "visible": visible}}
    with pytest.raises(
        UserError,
        match="Only 2 template vertices were seen by any view, too few to place the template; check the uv masks",
    ):
        MeanFusion().run(inputs, MeanFusion.Params())
    visible[1, 2] = True  # three
    res = MeanFusion().run(inputs, MeanFusion.Params())
    np.testing.assert_array_equal(res.arrays["seen"], [True, True, True, False, False, False])
    np.testing.assert_allclose(res.arrays["points"], placed, atol=1e-5)  # unseen rows: the aligned template
    assert res.attrs == {"vertices_seen": 3, "vertices_unseen": 3}
