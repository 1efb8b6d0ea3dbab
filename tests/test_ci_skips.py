""".ci/check_skips.py on the JUnit report of a real pytest run: which skips fail CI."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

from tests.helpers import PROJECT_ROOT

CHECK = PROJECT_ROOT / ".ci" / "check_skips.py"


def _suite(root):
    """A throw-away suite laid out like ours: two parity skips, a solver skip on an import, an ordinary skip."""
    (root / "tests" / "plugins").mkdir(parents=True)
    (root / "pytest.ini").write_text("[pytest]\n")
    for pkg in ("tests", "tests/plugins"):
        (root / pkg / "__init__.py").write_text("")
    (root / "tests" / "plugins" / "test_vggt_parity.py").write_text(
        textwrap.dedent(
            """
            import pytest

            def test_parity():
                pytest.skip("shared development data not found: /x (set VGGTFACE_SHARED)")
            """
        )
    )
    (root / "tests" / "plugins" / "test_pixel3dmm_parity.py").write_text(
        "import pytest\n\ndef test_tensors():\n    pytest.skip('shared development data not found: /x')\n"
    )
    (root / "tests" / "test_solve_x.py").write_text(
        "import pytest\n\ndef test_solver():\n    pytest.importorskip('no_such_module_vggtface')\n"
    )
    (root / "tests" / "test_other.py").write_text(
        "import pytest\n\ndef test_fine():\n    pytest.skip('needs a CUDA GPU')\n\ndef test_runs():\n    pass\n"
    )
    report = root / "junit.xml"
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}  # CI's own report options stay out
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={report}"],
        cwd=root,
        capture_output=True,
        text=True,
        env=env,
    )
    assert run.returncode == 0 and "1 passed, 4 skipped" in run.stdout, run.stdout + run.stderr
    return report


def _check(report, shared):
    return subprocess.run([sys.executable, str(CHECK), str(report), str(shared)], capture_output=True, text=True)


def test_skips_that_must_not_happen_fail_ci(tmp_path):
    report = _suite(tmp_path / "suite")
    shared = tmp_path / "shared"
    shared.mkdir()
    present = _check(report, shared)
    assert present.returncode == 1
    lines = [line for line in present.stderr.splitlines() if line.startswith("CI: skipped, must run:")]
    assert len(lines) == 3
    assert any("tests.plugins.test_vggt_parity::test_parity" in line for line in lines)
    assert any("tests.plugins.test_pixel3dmm_parity::test_tensors" in line for line in lines)
    assert any("tests.test_solve_x::test_solver" in line and "could not import" in line for line in lines)
    assert "test_fine" not in present.stderr  # an ordinary skip is no CI failure

    absent = _check(report, tmp_path / "no-shared")
    assert absent.returncode == 1  # a missing import fails even without the data
    assert "test_solver" in absent.stderr and "test_parity" not in absent.stderr and "test_tensors" not in absent.stderr


def test_a_clean_report_passes(tmp_path):
    report = tmp_path / "junit.xml"
    report.write_text(
        '<?xml version="1.0"?><testsuites><testsuite name="pytest"><testcase classname="tests.plugins.test_solve_ba" '
        'name="test_a"/></testsuite></testsuites>'
    )
    done = _check(report, tmp_path)
    assert done.returncode == 0 and "skip check passed" in done.stdout


def test_ci_runs_the_readme_commands_unchanged_then_the_check():
    readme = (PROJECT_ROOT / "README.md").read_text()
    script = (PROJECT_ROOT / ".ci" / "run").read_text()
    commands = [
        line.strip() for line in script.splitlines() if line.startswith(("python3 -m venv", ". .venv/bin/activate"))
    ]
    assert len(commands) == 2 and all(f"    {c}\n" in readme for c in commands)
    assert script.index("--junitxml") < script.index(commands[1]) < script.index("check_skips.py")


def test_ci_lints_with_the_projects_ruff_config_before_the_tests():
    pyproject = (PROJECT_ROOT / "pyproject.toml").read_text()
    ruff = pyproject[pyproject.index("[tool.ruff]") :]
    assert "line-length = 120" in ruff and 'select = ["E", "F", "W"]' in ruff
    script = (PROJECT_ROOT / ".ci" / "run").read_text()
    lint = next(line for line in script.splitlines() if line.startswith("ruff check"))
    assert script.index(lint) < script.index("python -m pytest")


def _check_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("check_skips", CHECK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_must_run_prefix_names_real_test_modules():
    """A prefix that matches no test module would let its skips pass unseen (as tests.test_solve_ did)."""
    check = _check_module()
    tests = [
        ".".join(p.relative_to(PROJECT_ROOT).with_suffix("").parts) for p in (PROJECT_ROOT / "tests").rglob("test_*.py")
    ]
    for prefix in (*check.MUST_RUN, *check.ALWAYS_RUN):
        assert any(t.startswith(prefix) for t in tests), (
            f".ci/check_skips.py: {prefix!r} matches no test module; fix or remove it"
        )
