"""Fault injection through the installed ``vggtface`` command (issue 23): every usage error, user
error and fault of the environment ends in one sentence on stderr with exit status 2 (SIGTERM:
143, one line), never a traceback, and nothing completed is lost; a bug still shows its
traceback and a line asking to report it.

Every case is one subprocess of the entry point, and the cases run at once: the module fixture
``started`` submits the cases of the selected tests to a pool of four threads, those that need no
workspace first, while one thread builds the 8-view synthetic capture and its completed oracle
workspace (one per test session; xdist workers share it through a file lock). Each case that needs
the workspace works on a hard-linked copy of it (the runner never rewrites a file in place: stores
are new files, JSON files are replaced). A test waits for its own cases and asserts on them.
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
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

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


def _env(extra: dict | None) -> dict:
    e = dict(os.environ, VGGTFACE_QUIET="1")
    e.pop("PYTHONPATH", None)
    e.update(extra or {})
    return e


def cli(args: list, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run the installed ``vggtface`` with ``args``; the completed process (text)."""
    return subprocess.run([str(_entry_point()), *map(str, args)], capture_output=True, text=True, env=_env(env),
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


def build(base: Path) -> tuple[Path, Path]:
    """(capture folder, completed workspace): ``vggtface synth --views 8`` and a full oracle run,
    made once under ``base``'s parent when xdist runs this (one per session)."""
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "cli-faults"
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


Built = tuple[Path, Path]
CASES: dict[str, tuple[str, int, Callable]] = {}
"""case key -> (the test that asserts on it, when it starts, the case: ``f(case_dir)`` or
``f(built, case_dir)``). Start 0: needs no workspace; 1: runs stages (started first of those
that need the workspace, so that no long case starts last); 2: refused before any stage."""


def case(test: str, key: str | None = None, start: int = 1):
    def register(fn: Callable) -> Callable:
        CASES[key or fn.__name__] = (test, start, fn)
        return fn

    return register


@pytest.fixture(scope="module")
def started(request, tmp_path_factory):
    """Case key -> Future of its result, for every case of the tests selected in this module."""
    here = sys.modules[__name__]
    selected = {item.originalname for item in request.session.items if getattr(item, "module", None) is here}
    chosen = {k: v for k, v in CASES.items() if v[0] in selected}
    pool = ThreadPoolExecutor(4)
    built: Future | None = None
    if any(start > 0 for _, start, _ in chosen.values()):
        built = pool.submit(build, tmp_path_factory.getbasetemp())

    def after_build(fn: Callable, case_dir: Path):
        return fn(built.result(), case_dir)

    futures = {}
    for start in (0, 1, 2):  # the cases without a workspace run while it is built
        for n, (key, (_, case_start, fn)) in enumerate(chosen.items()):
            if case_start == start:
                case_dir = tmp_path_factory.mktemp(f"case{n}-")
                futures[key] = pool.submit(after_build, fn, case_dir) if start else pool.submit(fn, case_dir)
    yield futures
    pool.shutdown(wait=True, cancel_futures=True)


def results(started: dict, test: str) -> dict:
    """Case key -> result of every case of ``test`` (the first case that raised raises here)."""
    return {key: started[key].result() for key, (owner, _, _) in CASES.items() if owner == test}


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
    (["export"], "No such command 'export' (did you mean 'report'?)"),
    (["bench", "synthetic", "--frob"], "Unrecognized arguments: --frob; see `vggtface bench synthetic --help`"),
    (["bench", "vggt", "--views", "abc"], "Argument --views: invalid int value"),
]

for _n, (_args, _match) in enumerate(USAGE):
    case("test_usage_errors_are_one_sentence_with_exit_2", f"usage {_n}", start=0)(
        lambda case_dir, args=_args: cli(args))


def test_usage_errors_are_one_sentence_with_exit_2(started):
    got = results(started, "test_usage_errors_are_one_sentence_with_exit_2")
    failures = []
    for n, (args, match) in enumerate(USAGE):
        try:
            err = one_sentence(got[f"usage {n}"], match)
            assert "--help`" in err, err
        except AssertionError as exc:
            failures.append(f"{args}: {exc}")
    assert not failures, "\n".join(failures)


for _args in ([], ["--help"]):
    case("test_no_arguments_and_help_print_the_help_with_exit_0", f"help {_args}", start=0)(
        lambda case_dir, args=_args: cli(args))


def test_no_arguments_and_help_print_the_help_with_exit_0(started):
    for proc in results(started, "test_no_arguments_and_help_print_the_help_with_exit_0").values():
        assert proc.returncode == 0 and "Usage: vggtface" in proc.stdout and not proc.stderr.strip(), proc


# faults refused before any stage runs --------------------------------------------------------
def _saved_bad_value(ws: Path, cap: Path, case_dir: Path) -> None:
    cfg = json.loads((ws / "config.json").read_text())
    cfg["solve"]["lam"] = -1
    replace_text(ws / "config.json", json.dumps(cfg))


def _escaping_current(ws: Path, cap: Path, case_dir: Path) -> None:
    replace_text(ws / "solve" / "current.json", json.dumps({"fingerprint": "../../../x"}))


def _malformed_lock(ws: Path, cap: Path, case_dir: Path) -> None:
    (ws / ".vggtface.lock").write_text('{"pid": "abc", "host": null}')


def _tampered_capture(ws: Path, cap: Path, case_dir: Path) -> None:
    """CAP2: the capture, its template identity recorded as made from other files."""
    tampered = shutil.copytree(cap, case_dir / "cap-tampered", copy_function=os.link)
    record = json.loads((tampered / "capture.json").read_text())
    record["template"]["identity"]["resources"] = {"files": "sha256:0123456789abcdef"}
    replace_text(tampered / "capture.json", json.dumps(record))


def _toml(text: str):
    def prepare(ws: Path, cap: Path, case_dir: Path) -> None:
        (case_dir / "c.toml").write_text(text)

    return prepare


def _config_dir(ws: Path, cap: Path, case_dir: Path) -> None:
    (case_dir / "dir.toml").mkdir()


def _site(entry_points: str):
    def prepare(ws: Path, cap: Path, case_dir: Path) -> None:
        write_site(case_dir / "site", entry_points, PLUGINS)

    return prepare


BARE = "[vggtface.tracks]\nbare = faultplugins:Bare\n"
CLASH = "[vggtface.tracks]\nknn-uv = faultplugins:Impostor\n"
SITE_ENV = {"PYTHONPATH": "DIR/site"}
REFUSED = {  # name -> (args, what stderr names, env, prepare(ws, cap, case_dir)); WS, CAP, DIR are replaced
    "1e309": (["run", "CAP", "-w", "WS", "--set", "solve.lam=1e309"], ("solve.lam", "finite"), None, None),
    "toml inf": (["run", "CAP", "-w", "WS", "-c", "DIR/c.toml"], ("solve.lam", "finite"), None,
                 _toml("[solve]\nlam = inf\n")),
    "toml guard = 1": (["run", "CAP", "-w", "WS", "-c", "DIR/c.toml"], ("solve.guard", "true or false"), None,
                       _toml("[solve]\nguard = 1\n")),
    "toml rounds = true": (["run", "CAP", "-w", "WS", "-c", "DIR/c.toml"], ("solve.rounds", "not true or false"),
                           None, _toml("[solve]\nrounds = true\n")),
    "bad value past --until": (["run", "CAP", "-w", "WS", "--set", "solve.lam=-1", "--until", "fusion"],
                               "solve.lam", None, None),
    "bad value in config.json": (["run", "CAP", "-w", "WS"], ("config.json", "--set solve.lam=VALUE", "--fresh"),
                                 None, _saved_bad_value),
    "force after until": (["run", "CAP", "-w", "WS", "--until", "tracks", "--force", "solve"],
                          "after --until tracks", None, None),
    "stage run, other stage's set": (["stage", "run", "tracks", "-w", "WS", "--set", "solve.lam=3"],
                                     "runs only the tracks stage", None, None),
    "config is a directory": (["run", "CAP", "-w", "WS", "-c", "DIR/dir.toml"], "is a directory", None, _config_dir),
    "set without a parameter": (["run", "CAP", "-w", "WS", "--set", "solve.=1"], "names no parameter", None, None),
    "one view": (["run", "CAP", "-w", "WS", "--set", "frames.views=1"], ("frames.views", "at least 2"), None, None),
    "malformed lock": (["run", "CAP", "-w", "WS", "--force", "texture"], "not one vggtface wrote", None,
                       _malformed_lock),
    "current.json escapes": (["inspect", "WS"], ("current.json", "damaged"), None, _escaping_current),
    "template files changed": (["run", "DIR/cap-tampered", "-w", "WS"], ("other contents", "0123456789abcdef"), None,
                               _tampered_capture),
    "plugin lacks summary and Params": (["run", "CAP", "-w", "WS", "--set", "tracks=bare"],
                                        ("faultplugins:Bare", "lacks summary and Params"), SITE_ENV, _site(BARE)),
    "plugin takes a built-in's name": (["run", "CAP", "-w", "WS"],
                                       ("'knn-uv'", "cannot replace a built-in", "faultplugins"), SITE_ENV,
                                       _site(CLASH)),
    "workspace under /proc": (["run", "CAP", "-w", "/proc/vggtface-x", *ORACLES], "/proc/vggtface-x", None, None),
    "workspace name of 300 characters": (["run", "CAP", "-w", "DIR/" + "a" * 300, *ORACLES], "shorter", None, None),
    "batch row with a bad value": (["batch", "CAP", "-w", "DIR/batch-root", "--set", "solve.lam=-1", "--until",
                                    "fusion", *ORACLES], "solve.lam", None, None),
    "empty workspace path": (["run", "CAP", "-w", ""], "The workspace path is empty", None, None),
    "empty input": (["run", "", "-w", "WS"], "The input is empty", None, None),
    "workspace of an unknown protocol": (["run", "CAP", "-w", "frob://x/ws"], ("frob://x/ws", "Protocol not known"),
                                         None, None),
    "batch root of an unknown protocol": (["batch", "CAP", "-w", "frob://x", *ORACLES],
                                          ("batch root frob://x", "Protocol not known"), None, None),
    "empty batch root": (["batch", "CAP", "-w", "", *ORACLES], "Give the batch root with -w ROOT", None, None),
    "s3 without credentials": (["run", "CAP", "-w", "s3://vggtface-no-such-bucket/ws", "--until", "frames"],
                               ("s3://vggtface-no-such-bucket/ws", "NoCredentialsError", "AWS_ACCESS_KEY_ID"),
                               {"AWS_EC2_METADATA_DISABLED": "true", "AWS_SHARED_CREDENTIALS_FILE": "DIR/none",
                                "AWS_CONFIG_FILE": "DIR/none"}, None),
}


def _refused_case(name: str):
    args, _, env, prepare = REFUSED[name]

    def run(built: Built, case_dir: Path):
        cap, done = built
        ws = copy_ws(done, case_dir / "ws")
        if prepare is not None:
            prepare(ws, cap, case_dir)
        before = stores(ws)
        config_before = (ws / "config.json").read_bytes()
        subst = {"WS": str(ws), "CAP": str(cap)}
        argv = [subst.get(a, a.replace("DIR/", f"{case_dir}/")) for a in args]
        env_now = {k: v.replace("DIR/", f"{case_dir}/") for k, v in (env or {}).items()}
        proc = cli(argv, env=env_now)
        listing = cli(["plugins", "tracks"], env=env_now).stdout if name == "plugin lacks summary and Params" else ""
        return proc, ws, before, config_before, listing

    return run


for _name in REFUSED:
    case("test_refused_before_any_stage_runs_and_nothing_lost", f"refused {_name}", start=2)(_refused_case(_name))


def test_refused_before_any_stage_runs_and_nothing_lost(started):
    got = results(started, "test_refused_before_any_stage_runs_and_nothing_lost")
    failures = []
    for name, (_, match, _, _) in REFUSED.items():
        proc, ws, before, config_before, listing = got[f"refused {name}"]
        try:
            one_sentence(proc, match)
            if (ws / ".vggtface.lock").exists() and name == "malformed lock":
                (ws / ".vggtface.lock").unlink()  # the user's file: left alone, as the sentence says
            nothing_lost(before, ws)
            assert (ws / "config.json").read_bytes() == config_before, "config.json changed"
            if name == "batch row with a bad value":
                assert not (ws.parent / "batch-root" / "cap").exists()  # refused before any capture was computed
            if name == "plugin lacks summary and Params":
                assert "BROKEN" in listing, listing
        except AssertionError as exc:
            failures.append(f"{name}: {exc}")
    assert not failures, "\n".join(failures)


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


@case("test_disk_full_mid_stage_keeps_the_completed_stores")
def disk_full(built: Built, case_dir: Path) -> None:
    """A real tmpfs with 1 MB free when this runs as root (the mesh store needs more), else a
    store write that fails with ENOSPC."""
    cap, done = built
    disk = case_dir / "disk"
    used = sum(-(-f.stat().st_size // 4096) * 4096 for f in done.rglob("*") if f.is_file())
    if _mount_tmpfs(disk, used + (1 << 20)):
        try:
            shutil.copytree(done, disk / "ws")
            run_disk_full(cap, disk / "ws", None)
        finally:
            _umount(disk)
    else:
        site = case_dir / "enospc-site"
        site.mkdir()
        (site / "sitecustomize.py").write_text(ENOSPC_SITE)
        env = {"PYTHONPATH": str(site), "VGGTFACE_TEST_ENOSPC": "/mesh/.tmp-"}
        run_disk_full(cap, copy_ws(done, case_dir / "ws"), env)


def run_disk_full(cap: Path, ws: Path, env: dict | None) -> None:
    before = stores(ws)
    proc = cli(["run", cap, "-w", ws, "--force", "mesh"], env=env)
    one_sentence(proc, ("No space left", "mesh", "completed stages are kept"))
    nothing_lost(before, ws)


def test_disk_full_mid_stage_keeps_the_completed_stores(started):
    results(started, "test_disk_full_mid_stage_keeps_the_completed_stores")  # the case asserts


@case("test_read_only_workspace_is_one_sentence")
def read_only(built: Built, case_dir: Path) -> str:
    cap, done = built
    disk = case_dir / "ro"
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
        return "read-only file system"
    if os.geteuid() == 0:
        return "skip"
    ws = shutil.copytree(done, case_dir / "ws")  # not root: a folder without write permission
    ws.chmod(0o555)
    try:
        one_sentence(cli(["run", cap, "-w", ws, "--force", "texture"]), "not writable")
    finally:
        ws.chmod(0o755)
    return "no write permission"


def test_read_only_workspace_is_one_sentence(started):
    if results(started, "test_read_only_workspace_is_one_sentence")["read_only"] == "skip":
        pytest.skip("root without mount(8): neither a read-only file system nor a permission can be set up")


@case("test_sigterm_after_pycolmap_is_one_line_exit_143_lock_released_partial_store_removed")
def sigterm(built: Built, case_dir: Path) -> None:
    cap, done = built
    ws = copy_ws(done, case_dir / "ws")
    before = stores(ws)
    proc = subprocess.Popen([str(_entry_point()), "run", str(cap), "-w", str(ws), "--force", "solve"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(None))
    deadline = time.time() + 60
    while time.time() < deadline and not any(ws.glob("mesh/.tmp-*")) and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)  # in the mesh stage: the solve has imported pyceres and pycolmap (glog)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Interrupted by SIGTERM") and "re-run to resume" in lines[0], err
    nothing_lost(before, ws, replaced=("solve", "mesh", "texture"))  # forced: replaced on commit; no lock, no .tmp-


def test_sigterm_after_pycolmap_is_one_line_exit_143_lock_released_partial_store_removed(started):
    results(started, "test_sigterm_after_pycolmap_is_one_line_exit_143_lock_released_partial_store_removed")


@case("test_verify_marks_a_damaged_store_and_the_next_run_recomputes_it")
def verify_then_run(built: Built, case_dir: Path) -> None:
    """A fusion chunk flipped (same size), the mesh store's zarr.json cut short, the texture store
    deleted while current.json names it: verify names all three, the next run recomputes them,
    warning about each, and keeps the rest."""
    cap, done = built
    ws = copy_ws(done, case_dir / "ws")
    fp = {s: json.loads((ws / s / "current.json").read_text())["fingerprint"] for s in ("fusion", "mesh", "texture")}
    chunk = next(p for p in sorted((ws / "fusion" / f"{fp['fusion']}.zarr").rglob("c/*")) if p.is_file())
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF  # the same size: only a full read finds it
    chunk.unlink()
    chunk.write_bytes(bytes(data))
    meta = ws / "mesh" / f"{fp['mesh']}.zarr" / "zarr.json"
    replace_text(meta, meta.read_text()[:100])
    shutil.rmtree(ws / "texture" / f"{fp['texture']}.zarr")
    one_sentence(cli(["verify", ws]), (*(f"{s}/{fp[s]}" for s in fp), "next run that uses them recomputes them"))
    again = cli(["run", cap, "-w", ws])
    assert again.returncode == 0, again.stderr
    ran = [line.split()[0] for line in again.stdout.splitlines() if " s " in line]
    assert ran == ["fusion", "mesh", "texture"], again.stdout
    assert all(line.split()[-1] == fp[line.split()[0]] for line in again.stdout.splitlines() if " s " in line)
    warned = again.stderr.strip().splitlines()
    assert [w.split()[1] for w in warned] == ["fusion", "mesh", "texture"], again.stderr
    assert not (ws / "fusion" / f"{fp['fusion']}.zarr" / "damaged.json").exists()  # a new store took its place


def test_verify_marks_a_damaged_store_and_the_next_run_recomputes_it(started):
    results(started, "test_verify_marks_a_damaged_store_and_the_next_run_recomputes_it")


@case("test_stage_run_rebuilds_a_deleted_upstream_store_as_stage_list_says")
def stage_run_rebuilds(built: Built, case_dir: Path) -> None:
    cap, done = built
    ws = copy_ws(done, case_dir / "ws")
    for store in (ws / "fusion").glob("*.zarr"):
        shutil.rmtree(store)
    listing = cli(["stage", "list", "-w", ws])
    assert f"`vggtface stage run texture -w {ws}` rebuilds them" in listing.stdout, listing.stdout
    rebuilt = cli(["stage", "run", "texture", "-w", ws])
    assert rebuilt.returncode == 0, rebuilt.stderr
    assert any(line.split()[:1] == ["fusion"] and " s " in line for line in rebuilt.stdout.splitlines()), rebuilt.stdout
    after = cli(["stage", "list", "-w", ws]).stdout
    assert "stale" not in after and "not run" not in after, after


def test_stage_run_rebuilds_a_deleted_upstream_store_as_stage_list_says(started):
    results(started, "test_stage_run_rebuilds_a_deleted_upstream_store_as_stage_list_says")


@case("test_a_ground_truth_in_millimetres_is_warned_and_read_with_its_unit")
def gt_unit(built: Built, case_dir: Path) -> None:
    """inspect --gt with the capture's ground truth written in mm: a warning naming --gt-unit mm;
    with --gt-unit mm the error picture is the one from the ground truth in metres (to rounding)."""
    import trimesh

    cap, done = built
    gt_m = trimesh.load(cap / "ground_truth.ply", process=False)
    gt_mm = case_dir / "gt_mm.ply"
    trimesh.Trimesh(gt_m.vertices * 1000.0, gt_m.faces, process=False).export(gt_mm)
    args = ["inspect", done, "solve", "--export"]
    wrong = cli([*args, case_dir / "wrong", "--gt", gt_mm])
    assert wrong.returncode == 0 and "--gt-unit mm" in wrong.stderr, wrong.stderr
    metres = cli([*args, case_dir / "m", "--gt", cap / "ground_truth.ply"])
    millimetres = cli([*args, case_dir / "mm", "--gt", gt_mm, "--gt-unit", "mm"])
    assert metres.returncode == 0 and millimetres.returncode == 0 and "Warning" not in millimetres.stderr
    import cv2
    import numpy as np

    pictures = {d: cv2.imread(str(next((case_dir / d).rglob("error_mm.png")))).astype(np.float64) for d in
                ("m", "mm", "wrong")}
    same = np.abs(pictures["m"] - pictures["mm"]).mean()
    assert same < 0.01 < np.abs(pictures["m"] - pictures["wrong"]).mean(), same  # float32 rounding of the x1000 file
    one_sentence(cli(["report", done, "-o", case_dir / "r.html", "--gt", gt_mm, "--gt-unit", "km"]), "--gt-unit km")


def test_a_ground_truth_in_millimetres_is_warned_and_read_with_its_unit(started):
    results(started, "test_a_ground_truth_in_millimetres_is_warned_and_read_with_its_unit")


@case("test_a_bug_shows_its_traceback_and_asks_for_a_report")
def bug(built: Built, case_dir: Path) -> None:
    cap, done = built
    ws = copy_ws(done, case_dir / "ws")
    site = write_site(case_dir / "site", "[vggtface.tracks]\nbuggy = faultplugins:Buggy\n", PLUGINS)
    proc = cli(["run", cap, "-w", ws, "--set", "tracks=buggy"], env={"PYTHONPATH": str(site)})
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" in proc.stderr and "KeyError" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("This is a bug in the plugin package faultplugins")
    assert not list(ws.rglob(".tmp-*")) and not (ws / ".vggtface.lock").exists()


def test_a_bug_shows_its_traceback_and_asks_for_a_report(started):
    results(started, "test_a_bug_shows_its_traceback_and_asks_for_a_report")
