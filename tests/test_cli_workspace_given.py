"""The commands that read a workspace, given a folder that is not one (a photo folder in place
of -w), a path that does not exist, or an empty folder: through the installed ``vggtface``."""

from __future__ import annotations

import numpy as np
from PIL import Image

from tests.cli_support import installed, installed_all, one_sentence

READERS = [
    ["inspect", "{ws}"],
    ["verify", "{ws}"],
    ["config", "{ws}"],
    ["report", "{ws}"],
    ["stage", "list", "-w", "{ws}"],
    ["stage", "run", "tracks", "-w", "{ws}"],
]


def _commands(ws) -> list[list[str]]:
    return [[str(a).replace("{ws}", str(ws)) for a in cmd] for cmd in READERS]


def test_a_photo_folder_given_as_the_workspace_is_one_sentence_and_left_as_it_was(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    Image.fromarray(np.full((32, 32, 3), 128, np.uint8)).save(photos / "IMG_0001.png")
    for cmd, proc in zip(READERS, installed_all(_commands(photos))):
        err = one_sentence(proc, str(photos), "is not a vggtface workspace", "config.json", "vggtface run")
        assert "Traceback" not in err, cmd
    assert sorted(p.name for p in photos.iterdir()) == ["IMG_0001.png"]  # nothing written into it


def test_a_missing_workspace_is_one_sentence_and_not_created(tmp_path):
    missing = tmp_path / "typo_ws"
    for proc in installed_all(_commands(missing)):
        one_sentence(proc, str(missing), "does not exist", f"vggtface run INPUT -w {missing}")
    assert not missing.exists()


def test_an_empty_folder_is_a_workspace_nothing_ran_in(tmp_path):
    empty = tmp_path / "fresh"
    empty.mkdir()
    proc = installed(["inspect", empty])
    assert proc.returncode == 0, proc.stderr
    assert "0 of 9 stage(s) with a current artifact" in proc.stdout
    proc = installed(["config", empty])
    assert proc.returncode == 0, proc.stderr
    assert "from the defaults (no config.json yet)" in proc.stdout


def test_a_batch_root_given_as_the_workspace_points_to_its_captures(tmp_path):
    root = tmp_path / "study"
    (root / "subject01").mkdir(parents=True)
    (root / "batch.csv").write_text("capture,status\nsubject01,done\n")
    one_sentence(installed(["inspect", root]), "is the root of a batch", f"{root}/NAME", "vggtface batch --status")
