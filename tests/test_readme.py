"""The README's `vggtface ...` commands name real commands and options: each parses (with --help added)."""

from __future__ import annotations

import re
import shlex

from tests.helpers import PROJECT_ROOT


def readme_commands() -> list[str]:
    """Every `vggtface ...` command of the README: code lines and inline code, `&&` chains split,
    comments dropped, optional parts ``[--x X]`` kept and alternatives ``a|b`` taken as ``a``."""
    text = (PROJECT_ROOT / "README.md").read_text()
    found = [line.strip() for line in text.splitlines() if line.startswith("    vggtface ")]
    found += [" ".join(m.split()) for m in re.findall(r"`(vggtface [^`]+)`", text)]
    found += [part.strip() for line in text.splitlines() for part in line.split("&&")[1:]]
    commands = []
    for line in found:
        for part in line.split("&&"):
            part = part.strip()
            if part.startswith("vggtface "):
                commands.append(re.sub(r"\[([^\]]*)\]", r"\1", part))
    return sorted(set(commands))


def test_the_readme_names_the_main_commands():
    verbs = {shlex.split(c, comments=True)[1] for c in readme_commands()}
    assert {"run", "stage", "inspect", "eval", "batch", "models", "bench", "demo", "report"} <= verbs


def test_every_readme_command_parses(capsys):
    from vggtface.cli import main

    for command in readme_commands():
        args = [a.split("|")[0] for a in shlex.split(command, comments=True)[1:]]
        code = main([*args, "--help"])
        err = capsys.readouterr().err
        assert code == 0, f"README: `{command}` does not parse: {err.strip()}"


def test_every_readme_set_names_a_real_plugin_or_parameter():
    from vggtface.config import defaults, merge, parse_overrides
    from vggtface.pipeline import validate_config

    for command in readme_commands():
        args = shlex.split(command, comments=True)
        if args[1] == "stage":  # a bare param=value of `stage run` belongs to its stage
            continue
        sets = [args[i + 1] for i, a in enumerate(args[:-1]) if a in ("--set", "-s")]
        validate_config(merge(defaults(), parse_overrides(sets)))
