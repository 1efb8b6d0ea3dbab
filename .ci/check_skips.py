"""CI skip check: fail when a test was skipped that must run here.

Usage: check_skips.py JUNIT_XML SHARED_DIR. A skip whose reason is a failed import (pytest's
``could not import``) always fails: every dependency the tests import is a required one. When
SHARED_DIR exists, a skip in the VGGT parity tests, the Pixel3DMM tests (tests/plugins/test_pixel3dmm*)
or a solver test (tests/plugins/test_solve_*) fails too: those skip only without the development
data. A skip of the report's browser test (tests/test_report.py, Chromium missing) always fails:
CI installs Chromium.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

MUST_RUN = ("tests.plugins.test_vggt_parity", "tests.plugins.test_pixel3dmm", "tests.plugins.test_solve_")
"""Test modules (dotted prefixes) that skip only without the development data; each matches a real
test file (tests/test_ci_skips.py checks it)."""
ALWAYS_RUN = ("tests.test_report",)
"""Test modules that never skip in CI."""


def bad_skips(junit: Path, shared_present: bool) -> list[str]:
    """'test id: reason' of every skip that must not happen."""
    out = []
    for case in ET.parse(junit).getroot().iter("testcase"):
        skipped = case.find("skipped")
        if skipped is None:
            continue
        where = case.get("classname", "")
        reason = skipped.get("message", "") or (skipped.text or "")
        test = f"{where}::{case.get('name', '')}"
        if "could not import" in reason or where.startswith(ALWAYS_RUN):
            out.append(f"{test}: {reason}")
        elif shared_present and where.startswith(MUST_RUN):
            out.append(f"{test}: {reason}")
    return out


def main(argv: list[str]) -> int:
    junit, shared = Path(argv[0]), Path(argv[1])
    bad = bad_skips(junit, shared.is_dir())
    for line in bad:
        print(f"CI: skipped, must run: {line}", file=sys.stderr)
    if bad:
        print(
            f"CI: {len(bad)} test(s) skipped that must run (shared data at {shared}: "
            f"{'present' if shared.is_dir() else 'absent'}).",
            file=sys.stderr,
        )
        return 1
    print(f"CI: skip check passed (shared data {'present' if shared.is_dir() else 'absent'}).")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
