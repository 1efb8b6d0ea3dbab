"""What the CLI fault tests share: the toy pipeline's settings, the clean-error check, a finished
toy workspace, a small synthetic capture, a port nothing listens on, the CLI in a subprocess."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from tests import toy_plugins as toy
from tests.helpers import PROJECT_ROOT
from vggtface.artifacts import Workspace
from vggtface.cli import main

TOYS = ["--set", "template=toy", "--set", "frames=toy", "--set", "geometry=toy", "--until", "geometry"]
"""The first three stages on the toy plugins (tests/toy_plugins.py; register them first)."""


def clean(capsys, argv: list[str], match: str, code: int = 2) -> str:
    """Run the CLI in-process; assert a clean error (exit ``code``, no traceback, one sentence
    of at most 400 characters and at most one more line) that contains ``match``; return it."""
    capsys.readouterr()
    got = main(argv)
    err = capsys.readouterr().err.strip()
    assert got == code, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert 1 <= len(lines) <= 2 and len(lines[0]) <= 400, err
    assert match in err, err
    return err


def kept(ws: Path, stages=("template", "frames", "geometry")) -> bool:
    """Whether every stage of ``stages`` still has a complete, verified current store in ``ws``."""
    w = Workspace(ws)
    return all(w.current(s) is not None and w.current(s).verify() == [] for s in stages)


def toy_workspace(capsys, tmp_path: Path) -> Path:
    """``tmp_path/ws`` with template, frames and geometry complete on the toy plugins."""
    toy.register_all()
    ws = tmp_path / "ws"
    assert main(["run", str(tmp_path), "-w", str(ws), *TOYS]) == 0
    capsys.readouterr()
    return ws


def synth_capture(out: Path) -> Path:
    """A small capture written by `vggtface synth` (procedural template, 3 views, 96 px)."""
    assert main(["synth", str(out), "--views", "3", "--size", "96"]) == 0
    return out


def closed_port() -> int:
    """A local TCP port nothing listens on (bound once, then released)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def cli_process(args: list[str], **env: str) -> tuple[subprocess.CompletedProcess, float]:
    """``python -m vggtface ARGS`` in a subprocess (quiet; ``env`` added; HF_HUB_OFFLINE and
    VGGTFACE_OFFLINE only if given there: the tests that use it are about the network): the
    finished process and its wall seconds."""
    full = dict(os.environ, VGGTFACE_QUIET="1", PYTHONPATH=str(PROJECT_ROOT), **env)
    for var in ("HF_HUB_OFFLINE", "VGGTFACE_OFFLINE"):
        if var not in env:
            full.pop(var, None)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "vggtface", *args], env=full, capture_output=True, text=True, timeout=120
    )
    return proc, time.perf_counter() - t0
