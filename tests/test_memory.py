"""The benchmarks' memory readings (vggtface.memory)."""

import subprocess
import sys

import pytest

from vggtface.memory import available_mb, mib, proc_kib

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self (Linux only)")


def test_mib_rounds_to_a_tenth_and_keeps_none():
    assert mib(2048) == 2.0
    assert mib(1100) == 1.1
    assert mib(None) is None


@linux
def test_an_unknown_field_reads_as_none():
    assert proc_kib("NoSuchField") is None


# In a fresh interpreter: in a long-lived test worker the allocator may serve the block from
# heap memory an earlier test freed but that is still resident, so the RSS would not grow.
_PEAK_PROBE = """
import numpy as np
from vggtface.memory import proc_kib, reset_peak
if not reset_peak():
    print("no-reset")
    raise SystemExit
before = proc_kib("VmRSS")
block = np.ones(64 * 2**20 // 8)  # 64 MiB, touched
print(before, proc_kib("VmHWM"))
"""


@linux
def test_the_peak_follows_an_allocation_after_a_reset():
    out = subprocess.run([sys.executable, "-c", _PEAK_PROBE], capture_output=True, text=True, check=True).stdout.split()
    if out == ["no-reset"]:
        pytest.skip("this kernel does not let the process reset its peak RSS")
    assert len(out) == 2 and "None" not in out, out  # both fields read
    before, peak = (int(v) for v in out)
    assert peak - before >= 60 * 1024, (before, peak)


@linux
def test_available_memory_is_a_positive_number_of_mib_below_the_total():
    free = available_mb()
    with open("/proc/meminfo", encoding="ascii") as fh:
        total = next(int(line.split()[1]) for line in fh if line.startswith("MemTotal:")) / 1024.0
    assert free is not None and 0 < free <= total
