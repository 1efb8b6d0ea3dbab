"""The benchmarks' memory readings (vggtface.memory)."""

import sys

import numpy as np
import pytest

from vggtface.memory import available_mb, mib, proc_kib, reset_peak

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self (Linux only)")


def test_mib_rounds_to_a_tenth_and_keeps_none():
    assert mib(2048) == 2.0
    assert mib(1100) == 1.1
    assert mib(None) is None


@linux
def test_an_unknown_field_reads_as_none():
    assert proc_kib("NoSuchField") is None


@linux
def test_the_peak_follows_an_allocation_after_a_reset():
    if not reset_peak():
        pytest.skip("this kernel does not let the process reset its peak RSS")
    before = proc_kib("VmRSS")
    block = np.ones(64 * 2**20 // 8)  # 64 MiB, touched
    peak = proc_kib("VmHWM")
    assert before is not None and peak is not None
    assert peak - before >= 60 * 1024, (before, peak)
    del block


@linux
def test_available_memory_is_a_positive_number_of_mib_below_the_total():
    free = available_mb()
    with open("/proc/meminfo", encoding="ascii") as fh:
        total = next(int(line.split()[1]) for line in fh if line.startswith("MemTotal:")) / 1024.0
    assert free is not None and 0 < free <= total
