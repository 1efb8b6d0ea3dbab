"""One home for benchmarks: every module of vggtface/bench/ is a `vggtface bench NAME` entry point;
`vggtface bench` answers help and refuses what it cannot run."""

from __future__ import annotations

import tomllib

from tests.cli_support import clean
from tests.helpers import PROJECT_ROOT, run_cli
from vggtface.cli import main


def test_every_bench_module_is_registered_and_nothing_lives_elsewhere():
    eps = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["vggtface.bench"]
    registered = {value.split(":")[0] for value in eps.values()}
    modules = {
        f"vggtface.bench.{p.stem}" for p in (PROJECT_ROOT / "vggtface" / "bench").glob("*.py") if p.stem != "__init__"
    }
    assert registered == modules
    assert all(value.endswith(":main") for value in eps.values())
    assert not (PROJECT_ROOT / "benchmarks").exists()


def test_bench_help_lists_each_benchmark_with_its_summary():
    out = run_cli(["bench", "help"])
    assert out.returncode == 0, out.stderr
    for name, summary in (
        ("synthetic", "every solver on identical inputs"),
        ("pipeline", "seconds per stage"),
        ("texture-report", "PSNR"),
    ):
        assert any(line.split()[:1] == [name] and summary in line for line in out.stdout.splitlines()), out.stdout


def test_bench_errors_exit_non_zero_and_help_answers(capsys):
    capsys.readouterr()
    assert main(["bench", "synthetic", "--cases", "bogus"]) != 0
    assert "bogus" in capsys.readouterr().err
    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert "synthetic" in out and "vggt" in out and "Unknown" not in out
    clean(capsys, ["bench", "bogus"], "Unknown benchmark 'bogus'")
