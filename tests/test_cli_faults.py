"""Fault injection through the installed ``vggtface`` command (issue 23): every usage error, user
error and fault of the environment ends in one sentence on stderr with exit status 2 (SIGTERM:
143, one line), never a traceback, and nothing completed is lost; a bug still shows its
traceback and a line asking to report it.

One 8-view synthetic capture and one completed workspace are built per test session (the xdist
workers of a session share them through a file lock); each case runs on a hard-linked copy of the workspace
(the runner never rewrites a file in place: stores are new files, JSON files are replaced).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import pytest

ORACLES = ["--set", "geometry=oracle", "--set", "uv=oracle"]
FAST = ["--set", "texture.size=128"]


def _entry_point() -> Path:
    exe = Path(sys.executable).with_name("vggtface")
    if not exe.exists():
        found = shutil.which("vggtface")
        if found is None:
            pytest.skip("the vggtface entry point is not installed (pip install -e .)")
        exe = Path(found)
    return exe


def cli(args: list[str], env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run the installed ``vggtface`` with ``args``; the completed process (text)."""
    e = dict(os.environ, VGGTFACE_QUIET="1")
    e.pop("PYTHONPATH", None)
    e.update(env or {})
    return subprocess.run([str(_entry_point()), *map(str, args)], capture_output=True, text=True, env=e,
                          timeout=timeout)


def one_sentence(proc: subprocess.CompletedProcess, match: str | tuple[str, ...], code: int = 2) -> str:
    """Assert exit ``code`` and a stderr of one line, ``Error: ...`` ending with a full stop,
    without a traceback, containing every ``match``; returns it."""
    err = proc.stderr.strip()
    assert proc.returncode == code, (proc.returncode, err[-3000:])
    assert "Traceback" not in err, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("Error: ") and err.endswith("."), err
    for m in (match,) if isinstance(match, str) else match:
        assert m in err, err
    return err


@contextmanager
def _exclusive(path: Path):
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """(capture folder, completed workspace): ``vggtface synth --views 8`` and a full oracle run."""
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "cli-faults"  # one per session
    root.mkdir(exist_ok=True)
    cap, ws = root / "cap", root / "ws"
    with _exclusive(root / ".lock"):
        if not (ws / "texture" / "current.json").exists():
            shutil.rmtree(cap, ignore_errors=True)
            shutil.rmtree(ws, ignore_errors=True)
            made = cli(["synth", cap, "--views", 8, "--size", 128])
            assert made.returncode == 0, made.stderr
            done = cli(["run", cap, "-w", ws, *ORACLES, *FAST])
            assert done.returncode == 0, done.stderr
    return cap, ws


def copy_ws(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, copy_function=os.link)
    return dst


def replace_text(path: Path, text: str) -> None:
    """Write ``path`` without touching a hard-linked original."""
    path.unlink(missing_ok=True)
    path.write_text(text)


def stores(ws: Path) -> dict[str, set]:
    """Stage -> {(file, size)} of every complete store, and the current fingerprints."""
    out: dict[str, set] = {}
    for stage_dir in sorted(p for p in ws.iterdir() if p.is_dir()):
        for store in stage_dir.glob("*.zarr"):
            meta = json.loads((store / "zarr.json").read_text())
            if meta.get("attributes", {}).get("complete") is True:
                out[f"{stage_dir.name}/{store.name}"] = {(str(f.relative_to(store)), f.stat().st_size)
                                                         for f in store.rglob("*") if f.is_file()}
        cur = stage_dir / "current.json"
        if cur.exists():
            out[f"{stage_dir.name}/current"] = {json.loads(cur.read_text()).get("fingerprint")}
    return out


def nothing_lost(before: dict, ws: Path, replaced: tuple[str, ...] = ()) -> None:
    """Every complete store of ``before`` is still there with the same files; the stores of the
    ``replaced`` stages (a forced re-run may commit new ones) are still complete."""
    after = stores(ws)
    for key, files in before.items():
        if key.split("/")[0] in replaced:
            assert key in after or key.endswith("/current"), f"{key} lost"
            continue
        assert key in after and files <= after[key], f"{key} changed or lost"
    leftovers = [p for p in ws.rglob(".tmp-*")] + list(ws.glob(".vggtface.lock"))
    assert not leftovers, leftovers


def write_site(site: Path, entry_points: str, code: str, name: str = "faultplugins") -> Path:
    """A distribution ``name`` (dist-info + module) on a folder for PYTHONPATH."""
    (site / name).mkdir(parents=True)
    (site / name / "__init__.py").write_text(code)
    dist = site / f"{name}-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(entry_points)
    return site


PLUGINS = '''
from vggtface.plugins.tracks.knn_uv import KnnUVTracks
from vggtface.plugin import Plugin


class Bare:  # no summary, no Params: not a Plugin
    name = "bare"
    version = "1"

    def run(self, inputs, params):
        return None


class Impostor(KnnUVTracks):
    summary = "a knn-uv that is not the built-in"


class Buggy(Plugin):
    stage = "tracks"
    name = "buggy"
    summary = "fails with a bug"

    def run(self, inputs, params):
        return {}["no such key"]
'''

# usage errors ------------------------------------------------------------------------------
USAGE = [
    (["run"], "Missing argument"),
    (["run", "--bogus"], "No such option: --bogus"),
    (["run", "x", "-w"], "Option '-w' requires an argument"),
    (["frob"], "No such command 'frob'"),
    (["stage"], "`vggtface stage` needs a command"),
    (["stage", "run"], "Missing argument"),
    (["synth", "--views", "abc", "o"], "Invalid value for '--views'"),
    (["run", "-dashdir", "-w", "WS"], "./-dashdir"),
    (["run", "x", "-w", "ws", "--until"], "Option '--until' requires an argument"),
    (["plugins", "tracks", "extra"], "unexpected extra argument"),
    (["run", "x", "-w", "ws", "--fresh=1"], "does not take a value"),
]


def test_usage_errors_are_one_sentence_with_exit_2(tmp_path):
    with ThreadPoolExecutor(4) as pool:
        procs = list(pool.map(lambda case: cli(case[0]), USAGE))
    for (args, match), proc in zip(USAGE, procs):
        err = one_sentence(proc, match)
        assert "--help`" in err, (args, err)


def test_no_arguments_and_help_print_the_help_with_exit_0():
    for args in ([], ["--help"]):
        proc = cli(args)
        assert proc.returncode == 0 and "Usage: vggtface" in proc.stdout and not proc.stderr.strip(), proc


# faults refused before any stage runs --------------------------------------------------------
def test_refused_before_any_stage_runs_and_nothing_lost(built, tmp_path):
    cap, done = built
    plugins_site = write_site(tmp_path / "site", "[vggtface.tracks]\nbare = faultplugins:Bare\n", PLUGINS)
    clash_site = write_site(tmp_path / "clash", "[vggtface.tracks]\nknn-uv = faultplugins:Impostor\n", PLUGINS)
    (tmp_path / "inf.toml").write_text("[solve]\nlam = inf\n")
    (tmp_path / "guard.toml").write_text("[solve]\nguard = 1\n")
    (tmp_path / "rounds.toml").write_text("[solve]\nrounds = true\n")
    (tmp_path / "dir.toml").mkdir()
    tampered = tmp_path / "cap-tampered"
    shutil.copytree(cap, tampered, copy_function=os.link)
    record = json.loads((tampered / "capture.json").read_text())
    record["template"]["identity"]["resources"] = {"files": "sha256:0123456789abcdef"}  # made from other files
    replace_text(tampered / "capture.json", json.dumps(record))

    def prepare_saved_bad_value(ws: Path) -> None:
        cfg = json.loads((ws / "config.json").read_text())
        cfg["solve"]["lam"] = -1
        replace_text(ws / "config.json", json.dumps(cfg))

    def prepare_escaping_current(ws: Path) -> None:
        replace_text(ws / "solve" / "current.json", json.dumps({"fingerprint": "../../../x"}))

    def prepare_malformed_lock(ws: Path) -> None:
        (ws / ".vggtface.lock").write_text('{"pid": "abc", "host": null}')

    long_name = tmp_path / ("a" * 300)
    plugins_env, clash_env = {"PYTHONPATH": str(plugins_site)}, {"PYTHONPATH": str(clash_site)}
    batch_root = tmp_path / "batch-root"
    cases = {  # name -> (args, what stderr names, env, prepare the workspace copy)
        "1e309": (["run", cap, "-w", "WS", "--set", "solve.lam=1e309"], ("solve.lam", "finite"), None, None),
        "toml inf": (["run", cap, "-w", "WS", "-c", tmp_path / "inf.toml"], ("solve.lam", "finite"), None, None),
        "toml guard = 1": (["run", cap, "-w", "WS", "-c", tmp_path / "guard.toml"],
                           ("solve.guard", "true or false"), None, None),
        "toml rounds = true": (["run", cap, "-w", "WS", "-c", tmp_path / "rounds.toml"],
                               ("solve.rounds", "not true or false"), None, None),
        "bad value past --until": (["run", cap, "-w", "WS", "--set", "solve.lam=-1", "--until", "fusion"],
                                   "solve.lam", None, None),
        "bad value in config.json": (["run", cap, "-w", "WS"], ("config.json", "--set solve.lam=VALUE", "--fresh"),
                                     None, prepare_saved_bad_value),
        "force after until": (["run", cap, "-w", "WS", "--until", "tracks", "--force", "solve"],
                              "after --until tracks", None, None),
        "stage run, other stage's set": (["stage", "run", "tracks", "-w", "WS", "--set", "solve.lam=3"],
                                         "runs only the tracks stage", None, None),
        "config is a directory": (["run", cap, "-w", "WS", "-c", tmp_path / "dir.toml"], "is a directory", None, None),
        "set without a parameter": (["run", cap, "-w", "WS", "--set", "solve.=1"], "names no parameter", None, None),
        "malformed lock": (["run", cap, "-w", "WS", "--force", "texture"], "not one vggtface wrote", None,
                           prepare_malformed_lock),
        "current.json escapes": (["inspect", "WS"], ("current.json", "damaged"), None, prepare_escaping_current),
        "template files changed": (["run", tampered, "-w", "WS"], ("other contents", "0123456789abcdef"), None, None),
        "plugin lacks summary and Params": (["run", cap, "-w", "WS", "--set", "tracks=bare"],
                                            ("faultplugins:Bare", "lacks summary and Params"), plugins_env, None),
        "plugin takes a built-in's name": (["run", cap, "-w", "WS"],
                                           ("'knn-uv'", "cannot replace a built-in", "faultplugins"), clash_env, None),
        "workspace under /proc": (["run", cap, "-w", "/proc/vggtface-x", *ORACLES], "/proc/vggtface-x", None, None),
        "workspace name of 300 characters": (["run", cap, "-w", long_name, *ORACLES], "shorter", None, None),
        "batch row with a bad value": (["batch", cap, "-w", batch_root, "--set", "solve.lam=-1", "--until", "fusion",
                                        *ORACLES], "solve.lam", None, None),
    }

    def run_case(name: str):
        args, match, env, prepare = cases[name]
        ws = copy_ws(done, tmp_path / f"ws-{len(name)}-{abs(hash(name)) % 10**8}")
        if prepare is not None:
            prepare(ws)
        before = stores(ws)
        config_before = (ws / "config.json").read_bytes()
        proc = cli([ws if a == "WS" else a for a in args], env=env)
        return name, proc, ws, before, config_before

    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(run_case, cases))
    failures = []
    for name, proc, ws, before, config_before in results:
        try:
            one_sentence(proc, cases[name][1])
            if (ws / ".vggtface.lock").exists() and name == "malformed lock":
                (ws / ".vggtface.lock").unlink()  # the user's file: left alone, as the sentence says
            nothing_lost(before, ws)
            assert (ws / "config.json").read_bytes() == config_before, "config.json changed"
        except AssertionError as exc:
            failures.append(f"{name}: {exc}")
    assert not failures, "\n".join(failures)
    assert not (batch_root / "cap").exists()  # refused before any capture was computed
    assert "BROKEN" in cli(["plugins", "tracks"], env={"PYTHONPATH": str(plugins_site)}).stdout


# faults while stages run --------------------------------------------------------------------
def _mount_tmpfs(path: Path, size: int) -> bool:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    path.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


ENOSPC_SITE = '''
import errno, os
marker = os.environ.get("VGGTFACE_TEST_ENOSPC")
if marker:
    import zarr.storage._local as local
    original = local._put
    def _put(path, value, exclusive=False):
        if marker in str(path):
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(path, value, exclusive=exclusive)
    local._put = _put
'''


def test_disk_full_mid_stage_keeps_the_completed_stores(built, tmp_path):
    """A real tmpfs with 1 MB free when this runs as root (the mesh store needs more), else a
    store write that fails with ENOSPC."""
    cap, done = built
    disk = tmp_path / "disk"
    used = sum(-(-f.stat().st_size // 4096) * 4096 for f in done.rglob("*") if f.is_file())
    env = None
    if _mount_tmpfs(disk, used + (1 << 20)):
        try:
            shutil.copytree(done, disk / "ws")
            run_disk_full(cap, disk / "ws", env)
        finally:
            _umount(disk)
    else:
        site = tmp_path / "enospc-site"
        site.mkdir()
        (site / "sitecustomize.py").write_text(ENOSPC_SITE)
        env = {"PYTHONPATH": str(site), "VGGTFACE_TEST_ENOSPC": "/mesh/.tmp-"}
        run_disk_full(cap, copy_ws(done, tmp_path / "ws"), env)


def run_disk_full(cap: Path, ws: Path, env: dict | None) -> None:
    before = stores(ws)
    proc = cli(["run", cap, "-w", ws, "--force", "mesh"], env=env)
    one_sentence(proc, ("No space left", "mesh", "completed stages are kept"))
    nothing_lost(before, ws)


def test_read_only_workspace_is_one_sentence(built, tmp_path):
    cap, done = built
    disk = tmp_path / "ro"
    if _mount_tmpfs(disk, 64 << 20):
        try:
            shutil.copytree(done, disk / "ws")
            subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True, capture_output=True)
            proc = cli(["run", cap, "-w", disk / "ws", "--force", "texture"])
            one_sentence(proc, ("not writable", "Read-only file system"))
            cached = cli(["run", cap, "-w", disk / "ws"])  # a fully cached run only reads
            assert cached.returncode == 0 and cached.stdout.count("cached") == 9, cached.stderr
        finally:
            _umount(disk)
    else:  # not root: a folder without write permission
        if os.geteuid() == 0:
            pytest.skip("root without mount(8): neither a read-only file system nor a permission can be set up")
        ws = shutil.copytree(done, tmp_path / "ws")
        ws.chmod(0o555)
        try:
            one_sentence(cli(["run", cap, "-w", ws, "--force", "texture"]), "not writable")
        finally:
            ws.chmod(0o755)


def test_sigterm_after_pycolmap_is_one_line_exit_143_lock_released_partial_store_removed(built, tmp_path):
    cap, done = built
    ws = copy_ws(done, tmp_path / "ws")
    before = stores(ws)
    env = dict(os.environ, VGGTFACE_QUIET="1")
    env.pop("PYTHONPATH", None)
    proc = subprocess.Popen([str(_entry_point()), "run", str(cap), "-w", str(ws), "--force", "solve"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 60
    while time.time() < deadline and not any(ws.glob("mesh/.tmp-*")) and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)  # in the mesh stage: the solve has imported pyceres and pycolmap (glog)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Interrupted by SIGTERM") and "re-run to resume" in lines[0], err
    nothing_lost(before, ws, replaced=("solve", "mesh", "texture"))  # forced: replaced on commit; no lock, no .tmp-


def test_verify_marks_a_damaged_store_and_the_next_run_recomputes_it(built, tmp_path):
    cap, done = built
    ws = copy_ws(done, tmp_path / "ws")
    fp = json.loads((ws / "fusion" / "current.json").read_text())["fingerprint"]
    chunk = next(p for p in sorted((ws / "fusion" / f"{fp}.zarr").rglob("c/*")) if p.is_file())
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF  # the same size: only a full read finds it
    chunk.unlink()
    chunk.write_bytes(bytes(data))
    one_sentence(cli(["verify", ws]), ("fusion/" + fp, "next run that uses them recomputes them"))
    again = cli(["run", cap, "-w", ws])
    assert again.returncode == 0, again.stderr
    ran = [line.split()[0] for line in again.stdout.splitlines() if line.strip().endswith(fp) and " s " in line]
    assert ran == ["fusion"], again.stdout
    assert not (ws / "fusion" / f"{fp}.zarr" / "damaged.json").exists()  # a new store took its place


def test_stage_run_rebuilds_a_deleted_upstream_store_as_stage_list_says(built, tmp_path):
    cap, done = built
    ws = copy_ws(done, tmp_path / "ws")
    for store in (ws / "fusion").glob("*.zarr"):
        shutil.rmtree(store)
    listing = cli(["stage", "list", "-w", ws])
    assert f"`vggtface stage run texture -w {ws}` rebuilds them" in listing.stdout, listing.stdout
    rebuilt = cli(["stage", "run", "texture", "-w", ws])
    assert rebuilt.returncode == 0, rebuilt.stderr
    assert any(line.split()[:1] == ["fusion"] and " s " in line for line in rebuilt.stdout.splitlines()), rebuilt.stdout
    after = cli(["stage", "list", "-w", ws]).stdout
    assert "stale" not in after and "not run" not in after, after


def test_a_bug_shows_its_traceback_and_asks_for_a_report(built, tmp_path):
    cap, done = built
    ws = copy_ws(done, tmp_path / "ws")
    site = write_site(tmp_path / "site", "[vggtface.tracks]\nbuggy = faultplugins:Buggy\n", PLUGINS)
    proc = cli(["run", cap, "-w", ws, "--set", "tracks=buggy"], env={"PYTHONPATH": str(site)})
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" in proc.stderr and "KeyError" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("This is a bug in the plugin package faultplugins")
    assert not list(ws.rglob(".tmp-*")) and not (ws / ".vggtface.lock").exists()
