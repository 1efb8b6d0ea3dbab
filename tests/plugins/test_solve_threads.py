"""The OpenBLAS thread limit the solvers run under (plugins/solve/threads.py)."""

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
