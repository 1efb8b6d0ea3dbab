"""The threads around a solve (plugins/solve/threads.py): the OpenBLAS limit and the work beside the solver."""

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


def test_work_beside_the_solver_starts_with_it_or_is_done_when_asked_for():
    import threading

    import pytest

    seen, on_worker = [], []

    def work(x):
        seen.append(threading.current_thread() is threading.main_thread())
        on_worker.append(threads.beside_solver())
        return 2 * x

    # never started: done in line, on the caller's thread, once
    alone = threads.Meanwhile(work, 3)
    threads.start_meanwhile()  # registered nowhere: nothing starts it
    assert seen == []
    assert alone.result() == 6 and alone.result() == 6 and seen == [True]
    alone.start()  # done already: not run again
    assert alone.result() == 6 and seen == [True]

    # registered: the solver's start runs it on a worker; outside the block, nothing is started any more
    seen.clear()
    beside, later = threads.Meanwhile(work, 4), threads.Meanwhile(work, 5)
    with threads.meanwhile(beside, None):
        threads.start_meanwhile()
        threads.start_meanwhile()  # a second solver run (a later round, the guard's fallback): not again
        assert beside.result() == 8
    threads.start_meanwhile()
    assert later.result() == 10
    assert seen == [False, True]
    assert on_worker == [False, True, False]  # in line, on the worker, in line again
    assert not threads.beside_solver()

    # its error reaches the caller when the result is asked for
    def fails():
        raise ValueError("no masks")

    failing = threads.Meanwhile(fails)
    with threads.meanwhile(failing):
        threads.start_meanwhile()
    with pytest.raises(ValueError, match="no masks"):
        failing.result()


def test_the_ceres_solve_starts_the_outline_beside_it(monkeypatch):
    """With masks, the default solve computes the outline on a worker thread, started by the Ceres run."""
    import threading

    import numpy as np

    from tests.helpers import solve_case
    from vggtface.plugins.solve import rounds
    from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba

    case = solve_case(views=4, rows=12, cols=10, noise_px=0.3, seed=1, size=128)
    masks = np.ones((4, 128, 128), np.float32)
    masks[:, :4] = 0.0
    on_main = []
    outline = rounds.outline_distance

    def recorded(*args):
        on_main.append(threading.current_thread() is threading.main_thread())
        return outline(*args)

    monkeypatch.setattr(rounds, "outline_distance", recorded)
    solution = ceres_topba(case.problem.with_(mask=masks), CeresTopBAParams(min_inliers=20))
    assert on_main == [False]
    assert solution.report["refine"]["silhouette"] == 10.0
