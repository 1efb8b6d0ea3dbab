"""The threads around a solve (plugins/solve/threads.py): the OpenBLAS and OpenCV limits."""

from __future__ import annotations

from vggtface.plugins.solve import threads

MAPS = """\
7f0000000000-7f0000001000 r-xp 00000000 08:01 123 /site-packages/numpy.libs/libscipy_openblas64_-32a4.so
7f0000001000-7f0000002000 r--p 00001000 08:01 123 /site-packages/numpy.libs/libscipy_openblas64_-32a4.so
7f0000002000-7f0000003000 r-xp 00000000 08:01 124 /opt/my libs/libopenblas.so.0
7f0000003000-7f0000004000 r-xp 00000000 08:01 125 /openblas-home/lib/libm.so.6
7f0000004000-7f0000005000 rw-p 00000000 00:00 0 [heap]
"""


def test_the_loaded_openblas_libraries_are_read_from_the_memory_map():
    # each library once, a path with a space whole, a folder named openblas is not a library
    assert threads._openblas_paths(MAPS) == [
        "/opt/my libs/libopenblas.so.0",
        "/site-packages/numpy.libs/libscipy_openblas64_-32a4.so",
    ]


def test_blas_threads_limits_and_restores_every_openblas():
    import scipy.linalg  # noqa: F401  (its own OpenBLAS, loaded as blas_threads loads it)

    libs = threads._openblas()
    assert libs, "numpy's OpenBLAS is loaded in this process and must be found"
    before = [int(get()) for _, get in libs]
    with threads.blas_threads(1):
        assert [int(get()) for _, get in threads._openblas()] == [1] * len(libs)
    assert [int(get()) for _, get in libs] == before


def test_opencv_threads_limits_and_restores_opencvs_pool():
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(3)
    try:
        with threads.opencv_threads(1):
            assert cv2.getNumThreads() == 1
        assert cv2.getNumThreads() == 3
    finally:
        cv2.setNumThreads(before)


def test_the_ceres_solve_computes_the_outline_once_on_its_own_thread_with_opencv_on_one(monkeypatch):
    """With masks, the default solve computes the outline distance once, on the caller's thread, with OpenCV's
    pool at one thread; the solve's CPU time is then its wall time's."""
    import threading

    import cv2
    import numpy as np

    from tests.helpers import solve_case
    from vggtface.plugins.solve import rounds
    from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba

    case = solve_case(views=4, rows=12, cols=10, noise_px=0.3, seed=1, size=128)
    masks = np.ones((4, 128, 128), np.float32)
    masks[:, :4] = 0.0
    calls = []
    outline = rounds.outline_distance

    def recorded(*args):
        calls.append((threading.current_thread() is threading.main_thread(), cv2.getNumThreads()))
        return outline(*args)

    monkeypatch.setattr(rounds, "outline_distance", recorded)
    solution = ceres_topba(case.problem.with_(mask=masks), CeresTopBAParams(min_inliers=20))
    assert calls == [(True, 1)]
    assert solution.report["refine"]["silhouette"] == 10.0
