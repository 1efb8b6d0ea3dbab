"""Memory readings for the benchmarks: this process's resident memory and the machine's available
memory (Linux ``/proc``; None elsewhere)."""

from __future__ import annotations


def _field_kib(path: str, field: str) -> int | None:
    """The KiB of the line ``FIELD: N kB`` of a /proc file; None where the file or the field is not there."""
    try:
        with open(path, encoding="ascii") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def proc_kib(field: str) -> int | None:
    """A ``/proc/self/status`` field in KiB (``VmRSS``: resident now, ``VmHWM``: peak since the
    last :func:`reset_peak`); None where the file or the field is not there."""
    return _field_kib("/proc/self/status", field)


def reset_peak() -> bool:
    """Reset the peak-RSS counter (``VmHWM``) to the present RSS; False where the kernel does
    not allow it, so that a later peak would include what came before."""
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def mib(kib: int | None) -> float | None:
    """KiB as MiB, to 0.1; None stays None."""
    return None if kib is None else round(kib / 1024.0, 1)


def available_mb() -> float | None:
    """MemAvailable of this machine in MiB (Linux), else None."""
    kib = _field_kib("/proc/meminfo", "MemAvailable")
    return None if kib is None else kib / 1024.0
