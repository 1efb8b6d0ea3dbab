"""The third-party plugin in examples/ is found through its entry point and runs via the CLI."""

from __future__ import annotations

import numpy as np

from vggtface.artifacts import Workspace

from tests.helpers import EXAMPLE_PLUGIN, install_as_distribution, run_cli, write_artifact


def _workspace_with_tracks(path):
    ws = Workspace(path)
    rng = np.random.default_rng(0)
    v, n = 3, 20
    truth = rng.normal(size=(n, 3)).astype(np.float32)
    cand = np.repeat(truth[None], v, 0)
    cand[2] += 5.0  # one view is far off: the median ignores it
    vis = np.ones((v, n), bool)
    vis[:, :4] = False  # four vertices unseen: filled from the template
    tracks = {
        "tracks": np.zeros((v, n, 2), np.float32),
        "visible": vis,
        "uv_distance": np.zeros((v, n), np.float32),
        "points": cand,
    }
    template = {
        "vertices": (2.0 * truth).astype(np.float32),
        "faces": np.array([[0, 1, 2]], np.int32),
        "uvs": np.zeros((n, 2), np.float32),
    }
    write_artifact(ws, "template", "p0", template)
    write_artifact(ws, "tracks", "t0", tracks)
    geometry = {
        "extrinsic": np.tile(np.eye(3, 4, dtype=np.float32), (v, 1, 1)),
        "intrinsic": np.tile(np.eye(3, dtype=np.float32), (v, 1, 1)),
    }
    write_artifact(ws, "geometry", "g0", geometry)
    return ws, truth


def test_example_plugin_is_listed_and_runs_through_the_cli(tmp_path):
    site = tmp_path / "site"
    install_as_distribution(EXAMPLE_PLUGIN, site)
    path = [site, EXAMPLE_PLUGIN]
    listing = run_cli(["plugins", "fusion"], extra_path=path)
    assert listing.returncode == 0, listing.stderr
    assert "median" in listing.stdout and "min_views" in listing.stdout

    ws, truth = _workspace_with_tracks(tmp_path / "ws")
    proc = run_cli(
        ["stage", "run", "fusion", "-w", str(tmp_path / "ws"), "--plugin", "median", "--set", "min_views=2"],
        extra_path=path,
    )
    assert proc.returncode == 0, proc.stderr
    art = ws.current("fusion")
    assert art.attrs["plugin"] == "median" and art.attrs["params"] == {"min_views": 2}
    np.testing.assert_allclose(art["points"], truth, atol=1e-5)
    np.testing.assert_array_equal(art["seen"], np.arange(20) >= 4)

    bad = run_cli(
        ["stage", "run", "fusion", "-w", str(tmp_path / "ws"), "--plugin", "median", "--set", "min_views=0"],
        extra_path=path,
    )
    assert bad.returncode == 2 and "fusion.min_views" in bad.stderr and "Traceback" not in bad.stderr
