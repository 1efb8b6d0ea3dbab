"""vggtface.errors: faults of the environment told as one sentence that names what to change:
``-w`` only for a command that has one."""

from __future__ import annotations

import errno

from vggtface.errors import environment_fault, os_error_sentence


def test_the_sentence_names_w_only_for_a_command_that_writes_there():
    rofs = OSError(errno.EROFS, "Read-only file system", "/mnt/x")
    full = OSError(errno.ENOSPC, "No space left on device", "/mnt/x")
    assert "give -w a folder on a writable disk" in os_error_sentence(rofs, option="-w")
    assert "completed stages are kept" in os_error_sentence(full, option="-w")
    for exc in (rofs, full):
        text = os_error_sentence(exc, option=None)
        assert "/mnt/x" in text and "-w" not in text and "stages" not in text, text
    wrapped = RuntimeError("writing failed")
    wrapped.__cause__ = rofs
    assert environment_fault(wrapped, None, None) == os_error_sentence(rofs, option=None)
    assert environment_fault(ValueError("not ours to tell"), None, None) is None
