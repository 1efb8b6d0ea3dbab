"""CLI: user mistakes print one sentence and exit non-zero without a traceback."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface.artifacts import Workspace
from vggtface.cli import main

from tests import toy_plugins as toy
from tests.helpers import run_cli


@pytest.fixture(autouse=True)
def _toys():
    toy.register_all()
    yield


def one_sentence_error(capsys, argv, match):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert err.startswith("Error: ")
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert match in err, err
    return err


def toy_args(ws):
    return [
        "-w",
        str(ws),
        "--set",
        "template=toy",
        "--set",
        "frames=toy",
        "--set",
        "geometry=toy",
        "--until",
        "geometry",
    ]


def test_missing_input_folder(capsys, tmp_path):
    one_sentence_error(capsys, ["run", str(tmp_path / "nope"), "-w", str(tmp_path / "ws")], "does not exist")


def test_unknown_plugin(capsys, tmp_path):
    one_sentence_error(
        capsys,
        ["run", str(tmp_path), *toy_args(tmp_path / "ws"), "--set", "geometry=magic"],
        "Unknown geometry plugin 'magic'",
    )


def test_unknown_stage_in_set(capsys, tmp_path):
    one_sentence_error(
        capsys, ["run", str(tmp_path), "-w", str(tmp_path / "ws"), "--set", "sovle.x=1"], "unknown stage 'sovle'"
    )


def test_bad_parameter_value_and_name(capsys, tmp_path):
    one_sentence_error(
        capsys, ["run", str(tmp_path), *toy_args(tmp_path / "ws"), "--set", "geometry.depth=-1"], "geometry.depth"
    )
    one_sentence_error(
        capsys,
        ["run", str(tmp_path), *toy_args(tmp_path / "ws"), "--set", "geometry.dept=1"],
        "Unknown parameter geometry.dept",
    )


def test_a_rule_over_two_parameters_names_both(capsys, tmp_path):
    err = one_sentence_error(
        capsys,
        [
            "stage",
            "run",
            "solve",
            "-w",
            str(tmp_path),
            "--set",
            "solve.linear_solver=CGNR",
            "--set",
            "solve.trust_region=dogleg",
        ],
        "Invalid parameters for the solve plugin 'ceres-topba'",
    )
    assert "solve.trust_region=levenberg-marquardt" in err


def test_stage_run_without_upstream(capsys, tmp_path):
    (tmp_path / "ws").mkdir()
    one_sentence_error(capsys, ["stage", "run", "tracks", "-w", str(tmp_path / "ws")], "needs the 'template' artifact")


def test_stage_run_on_missing_workspace(capsys, tmp_path):
    one_sentence_error(capsys, ["stage", "run", "tracks", "-w", str(tmp_path / "ws")], "does not exist")


def test_bad_config_file(capsys, tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[solve\n")
    one_sentence_error(
        capsys, ["run", str(tmp_path), "-w", str(tmp_path / "ws"), "--config", str(cfg)], "is not valid TOML"
    )
    one_sentence_error(
        capsys,
        ["run", str(tmp_path), "-w", str(tmp_path / "ws"), "--config", str(tmp_path / "no.toml")],
        "does not exist",
    )


def test_run_stage_run_and_stage_list(capsys, tmp_path):
    ws = tmp_path / "ws"
    assert main(["run", str(tmp_path), *toy_args(ws), "--set", "geometry.depth=2"]) == 0
    out = capsys.readouterr().out
    assert "geometry" in out and "toy" in out
    np.testing.assert_allclose(Workspace(ws).current("geometry")["depth"], 14.0)
    # stage run re-uses the saved configuration, with overrides for that stage
    assert main(["stage", "run", "geometry", "-w", str(ws), "--set", "depth=3"]) == 0
    np.testing.assert_allclose(Workspace(ws).current("geometry")["depth"], 21.0)
    capsys.readouterr()
    assert main(["stage", "list", "-w", str(ws)]) == 0
    table = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in table.splitlines()[1:]}
    assert rows["geometry"][1] == "complete" and rows["geometry"][-1] == "2"
    assert rows["solve"][1:3] == ["not", "run"]


def test_config_file_and_set_precedence(capsys, tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('template = "toy"\nframes = "toy"\n[geometry]\nplugin = "toy"\ndepth = 5.0\n')
    ws = tmp_path / "ws"
    assert main(["run", str(tmp_path), "-w", str(ws), "--config", str(cfg), "--until", "geometry"]) == 0
    np.testing.assert_allclose(Workspace(ws).current("geometry")["depth"], 35.0)
    assert (
        main(
            [
                "run",
                str(tmp_path),
                "-w",
                str(ws),
                "--config",
                str(cfg),
                "--set",
                "geometry.depth=1",
                "--until",
                "geometry",
            ]
        )
        == 0
    )
    np.testing.assert_allclose(Workspace(ws).current("geometry")["depth"], 7.0)


def test_subprocess_error_has_no_traceback(tmp_path):
    proc = run_cli(["run", str(tmp_path / "missing"), "-w", str(tmp_path / "ws")])
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("Error: Input") and len(proc.stderr.strip().splitlines()) == 1


def test_help_lists_the_verbs():
    proc = run_cli(["--help"])
    assert proc.returncode == 0
    lines = proc.stdout.splitlines()
    start = next(i for i, line in enumerate(lines) if "Commands" in line)
    listed = {
        line.strip("│ ").split()[0]
        for line in lines[start + 1 :]
        if line.startswith("│ ") and not line.startswith("│  ")
    }
    assert {
        "run",
        "stage",
        "plugins",
        "inspect",
        "demo",
        "eval",
        "synth",
        "bench",
    } <= listed  # each as a command of the panel
    for verb in ("run", "stage", "plugins", "inspect", "demo", "eval", "synth"):
        assert main([verb, "--help"]) == 0, verb  # and each answers its own --help


def _commands(command, path=("vggtface",)):
    """Every click command under ``command`` with its path of names."""
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from _commands(sub, (*path, name))


def test_every_help_paragraph_is_one_line_of_source():
    """typer (0.29) prints the paragraphs after a help text's first with their line breaks as written, so a
    docstring wrapped at the source's width prints ragged lines; each paragraph must be one line."""
    import typer.main

    from vggtface.cli import app

    ragged = [
        " ".join(path)
        for path, command in _commands(typer.main.get_command(app))
        if any("\n" in para.strip() for para in (command.help or "").split("\n\n")[1:])
    ]
    assert ragged == []
    proc = run_cli(["run", "--help"], env={"COLUMNS": "200"})
    assert "comes from its config.json, then --config, then --set." in proc.stdout


def test_the_bug_line_names_the_tracker_of_the_installed_metadata(monkeypatch):
    import importlib.metadata

    from vggtface import cli

    class Meta:
        def __init__(self, urls):
            self.urls = urls

        def get_all(self, key):
            return self.urls if key == "Project-URL" else None

    urls = ["Homepage, https://example.org/vggtface", "Issues, https://example.org/vggtface/issues"]
    monkeypatch.setattr(importlib.metadata, "metadata", lambda name: Meta(urls))
    assert cli._issues_url() == "https://example.org/vggtface/issues"
    monkeypatch.setattr(importlib.metadata, "metadata", lambda name: Meta(urls[:1]))
    assert cli._issues_url() == cli.ISSUES_PLACEHOLDER
