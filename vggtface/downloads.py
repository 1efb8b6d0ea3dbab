"""Model files on first use: their state on disk, their download, their checksums.

Plugins declare what they need as :class:`~vggtface.plugin.WeightFile` (``Plugin.weights``);
this module never imports a plugin. Sources:

- HTTP(S) (``url``): written to ``<file>.part``, resumed with a ``Range`` request after an
  interruption, renamed to the file only when complete: the bytes received equal the server's
  ``Content-Length`` (``Content-Range`` total when resumed) and are at least half the declared
  approximate size (an error page is not a checkpoint). A server that ignores ``Range`` gets
  the file again from its start.
- Google Drive (``gdrive_id``): gdown (imported when used) into ``<file>.part``, then the same
  checks and rename.
- The Hugging Face hub (``hub_repo``): ``huggingface_hub`` into its own cache (its own resume and
  partial files); the cached blob's name is the file's sha256 (the hub's LFS id), the checksum
  that ``verify`` compares.

Checksums: a pinned ``sha256`` must match; otherwise the sha256 of the first complete download
is recorded (``<user cache>/models/records/``) and compared afterwards: whenever the file's size
or modification time differ from the record, and always with ``verify``. A file put in place by
hand is recorded the first time a run uses it (trust on first use).

Environment: ``VGGTFACE_OFFLINE=1`` (``--offline``) forbids every download; ``HF_HUB_OFFLINE=1``
forbids hub downloads. ``VGGTFACE_MODELS_URL_<NAME>`` (the file's name upper-cased, ``-`` as
``_``) replaces the source of a URL or Google Drive file by that URL (a mirror); the hub's
mirror is ``HF_ENDPOINT``. Sizes are bytes; "about" sizes are shown in MB or GB (10^6, 10^9).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

from vggtface import __version__
from vggtface.errors import UserError
from vggtface.plugin import WeightFile
from vggtface.progress import byte_progress, enabled
from vggtface.user_cache import user_cache_dir

OFFLINE_VAR = "VGGTFACE_OFFLINE"
URL_VAR_PREFIX = "VGGTFACE_MODELS_URL_"
GDRIVE_URL = "https://drive.google.com/uc?id={id}"
CHUNK = 1 << 20
MIN_FRACTION = 0.5
"""A download smaller than this fraction of the declared approximate size is refused."""
_TRUE = ("1", "true", "yes", "on")

Echo = Callable[[str], None]


def _truthy(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() in _TRUE


def offline_reason(wf: WeightFile) -> str | None:
    """Why downloads of ``wf`` are switched off here (``VGGTFACE_OFFLINE`` / ``HF_HUB_OFFLINE``), or None."""
    if _truthy(OFFLINE_VAR):
        return f"offline mode is on, by --offline or {OFFLINE_VAR}=1"
    if wf.source == "hub" and _truthy("HF_HUB_OFFLINE") and not override_url(wf):
        return "HF_HUB_OFFLINE is set"
    return None


def url_variable(wf: WeightFile) -> str:
    """The environment variable that replaces ``wf``'s source by a URL."""
    return URL_VAR_PREFIX + re.sub(r"[^A-Z0-9]", "_", wf.name.upper())


def override_url(wf: WeightFile) -> str:
    """The URL from :func:`url_variable` for a URL or Drive file ('' when unset; the hub's mirror is HF_ENDPOINT)."""
    return "" if wf.source == "hub" else os.environ.get(url_variable(wf), "").strip()


def hub_endpoint() -> str:
    """The hub's base URL (``HF_ENDPOINT``, as huggingface_hub reads it, else huggingface.co)."""
    return (os.environ.get("HF_ENDPOINT") or "https://huggingface.co").rstrip("/")


def source_url(wf: WeightFile) -> str:
    """Where ``wf`` is fetched from, as a URL (the override, the URL, Drive's, or the hub's)."""
    if override_url(wf):
        return override_url(wf)
    if wf.source == "url":
        return wf.url
    if wf.source == "gdrive":
        return GDRIVE_URL.format(id=wf.gdrive_id)
    return f"{hub_endpoint()}/{wf.hub_repo}/resolve/{wf.hub_revision or 'main'}/{wf.hub_filename}"


def describe_source(wf: WeightFile) -> str:
    """A short origin for listings: the URL, ``Google Drive <id>`` or ``<endpoint>/<repo>@<revision>``."""
    if override_url(wf):
        return f"{override_url(wf)} ({url_variable(wf)})"
    if wf.source == "gdrive":
        return f"Google Drive file {wf.gdrive_id}"
    if wf.source == "hub":
        return f"{hub_endpoint()}/{wf.hub_repo}@{wf.hub_revision or 'main'}"
    return wf.url


def about(size: int | None) -> str:
    """``about 2.1 GB`` / ``about 85 MB`` / ``size unknown``."""
    if not size:
        return "size unknown"
    if size >= 1e9:
        return f"about {size / 1e9:.2g} GB"
    if size >= 1e6:
        return f"about {size / 1e6:.3g} MB" if size >= 1e8 else f"about {size / 1e6:.2g} MB"
    return f"about {max(1, round(size / 1e3))} kB"


# ------------------------------------------------------------------------------------ the hub
def hub_cache_dir() -> Path:
    """huggingface_hub's cache folder (``HF_HUB_CACHE``, else ``HF_HOME``/hub, else ~/.cache/huggingface/hub)."""
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    home = os.environ.get("HF_HOME") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"), "huggingface")
    return Path(home).expanduser() / "hub"


def _hub_repo_dir(wf: WeightFile) -> Path:
    return hub_cache_dir() / ("models--" + wf.hub_repo.replace("/", "--"))


def _hub_commit(wf: WeightFile) -> str:
    """The commit of the declared revision: itself when it is a commit hash, else what the
    cache's ``refs/<revision>`` says ('' when unknown)."""
    rev = wf.hub_revision or "main"
    if re.fullmatch(r"[0-9a-f]{40}", rev):
        return rev
    try:
        return (_hub_repo_dir(wf) / "refs" / rev).read_text().strip()
    except OSError:
        return ""


def file_path(wf: WeightFile) -> Path:
    """Where ``wf`` lives: its ``path``, or for a hub file its snapshot path in the hub cache."""
    if wf.path is not None:
        return Path(wf.path)
    commit = _hub_commit(wf) or (wf.hub_revision or "main")
    return _hub_repo_dir(wf) / "snapshots" / commit / wf.hub_filename


def _hub_blob_sha(path: Path) -> str:
    """The sha256 the hub gave a cached file: its blob's name when it is one (LFS files)."""
    try:
        name = path.resolve().name
    except OSError:
        return ""
    return name if re.fullmatch(r"[0-9a-f]{64}", name) else ""


# ---------------------------------------------------------------------------------- records
def _record_path(path: Path) -> Path:
    key = hashlib.sha256(str(path.absolute()).encode()).hexdigest()[:24]
    return user_cache_dir() / "models" / "records" / f"{key}.json"


def read_record(path: Path) -> dict | None:
    """The checksum recorded for ``path`` (``sha256``, ``size``, ``mtime_ns``, ``source``, ``recorded``), or None."""
    try:
        rec = json.loads(_record_path(path).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("path") == str(path.absolute()) else None


def write_record(path: Path, sha256: str, source: str) -> None:
    """Record ``path``'s sha256 with its current size and modification time (atomic; best effort)."""
    st = path.stat()
    rec = {
        "path": str(path.absolute()),
        "sha256": sha256,
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "source": source,
        "recorded": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    target = _record_path(path)
    tmp = target.with_name(f".{target.name}.{os.getpid()}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(rec, indent=1) + "\n")
        os.replace(tmp, target)
    except OSError:  # a read-only cache: the file is still complete, only unrecorded
        tmp.unlink(missing_ok=True)


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(CHUNK), b""):
            h.update(block)
    return h.hexdigest()


# ------------------------------------------------------------------------------------- state
@dataclass(frozen=True)
class FileState:
    """What is on disk for one weight file.

    status: ``missing``; ``partial`` (an unfinished download; ``size`` = its bytes so far);
    ``present`` (complete, checksum not yet known to us: never recorded, or not hashed now);
    ``recorded`` (size and time as recorded after a checked download: unchanged since);
    ``checksum ok`` (hashed now and equal to the pinned / recorded / hub checksum);
    ``checksum mismatch`` (hashed now and different: damaged or replaced);
    ``too small`` (less than half the declared size: a truncated or wrong file).
    """

    file: WeightFile
    path: Path
    status: str
    size: int | None = None
    expected_sha256: str = ""
    actual_sha256: str = ""

    @property
    def usable(self) -> bool:
        return self.status in ("present", "recorded", "checksum ok")


def _partial_size(wf: WeightFile, path: Path) -> int | None:
    """Bytes of an unfinished download of ``wf`` (ours, gdown's or huggingface_hub's), or None."""
    if wf.source == "hub":
        blobs = _hub_repo_dir(wf) / "blobs"
        parts = list(blobs.glob("*.incomplete")) if blobs.is_dir() else []
    else:
        parts = list(path.parent.glob(path.name + ".part*")) if path.parent.is_dir() else []
    parts = [p for p in parts if p.is_file()]
    return max(p.stat().st_size for p in parts) if parts else None


def check(wf: WeightFile, verify: bool = False) -> FileState:
    """The state of ``wf`` on disk. Hashes the file only when ``verify``, or when it has a
    record (or a pinned checksum) and its size or modification time no longer match the record."""
    path = file_path(wf)
    if not path.is_file():
        part = _partial_size(wf, path)
        return FileState(wf, path, "partial" if part is not None else "missing", part)
    st = path.stat()
    if wf.size and wf.source != "hub" and not override_url(wf) and st.st_size < MIN_FRACTION * wf.size:
        return FileState(wf, path, "too small", st.st_size)
    rec = read_record(path)
    expected = wf.sha256 or (_hub_blob_sha(path) if wf.source == "hub" else "") or (rec or {}).get("sha256", "")
    unchanged = rec is not None and rec.get("size") == st.st_size and rec.get("mtime_ns") == st.st_mtime_ns
    if unchanged and not verify and (not wf.sha256 or rec.get("sha256") == wf.sha256):
        return FileState(wf, path, "recorded", st.st_size, expected, rec.get("sha256", ""))
    if not expected or (not verify and rec is None):
        return FileState(wf, path, "present", st.st_size, expected)
    actual = sha256_of(path)
    if actual != expected:
        return FileState(wf, path, "checksum mismatch", st.st_size, expected, actual)
    if wf.source != "hub":
        write_record(path, actual, (rec or {}).get("source", "checked"))
    return FileState(wf, path, "checksum ok", st.st_size, expected, actual)


def trust(wf: WeightFile) -> FileState:
    """:func:`check` for a run: a present file without a record is hashed and recorded now
    (trust on first use; against the pinned checksum when there is one). Hub files are left to
    huggingface_hub (``verify`` compares them with the hub's checksum)."""
    state = check(wf)
    if state.status != "present" or wf.source == "hub":
        return state
    actual = sha256_of(state.path)
    if wf.sha256 and actual != wf.sha256:
        return FileState(wf, state.path, "checksum mismatch", state.size, wf.sha256, actual)
    write_record(state.path, actual, "found in place")
    return FileState(wf, state.path, "checksum ok", state.size, actual, actual)


def capitalised(sentence: str) -> str:
    return sentence[:1].upper() + sentence[1:]


def mismatch_sentence(state: FileState) -> str:
    """One sentence on a file that is there but wrong (``checksum mismatch`` or ``too small``)."""
    wf = state.file
    if state.status == "too small":
        return (
            f"The {wf.purpose} file {state.path} has only {state.size} bytes where {about(wf.size)} were expected "
            f"(truncated or another file): delete it and run `vggtface models download {wf.group}`."
        )
    against = (
        "its pinned sha256"
        if wf.sha256
        else "the sha256 the hub gave it"
        if wf.source == "hub"
        else "the sha256 recorded at its first download"
    )
    return (
        f"The {wf.purpose} file {state.path} does not match {against} ({state.expected_sha256[:12]}..., now "
        f"{state.actual_sha256[:12]}...): it is damaged or was replaced; delete it and run "
        f"`vggtface models download {wf.group}`."
    )


# --------------------------------------------------------------------------------- messages
def manual_command(wf: WeightFile) -> str:
    """A command that fetches ``wf`` by hand (on another machine)."""
    if override_url(wf) or wf.source == "url":
        return f"curl -L -o {wf.filename} {source_url(wf)}"
    if wf.source == "gdrive":
        return f"gdown {wf.gdrive_id} -O {wf.filename}"
    rev = f" --revision {wf.hub_revision}" if wf.hub_revision and wf.hub_revision != "main" else ""
    return f"huggingface-cli download {wf.hub_repo} {wf.hub_filename}{rev}"


def refusal(wf: WeightFile, reason: str) -> str:
    """One sentence: ``wf`` is missing and cannot be fetched (``reason``), the command that
    fetches it elsewhere and the path to put it at."""
    local = f", or set {wf.local_param}=/path/to/{wf.filename}" if wf.local_param else ""
    return (
        f"the {wf.purpose} file {wf.filename} ({about(wf.size)}) is not at {file_path(wf)} and cannot be downloaded "
        f"({reason}): fetch it where there is network with `{manual_command(wf)}` (or `vggtface models download "
        f"{wf.group}`) and put it at {file_path(wf)}{local}."
    )


def reachable(url: str, timeout: float = 1.0) -> bool:
    """Whether a TCP connection to ``url``'s host opens within ``timeout`` seconds (a quick probe,
    so that a machine without network fails in seconds, not after a client's retries)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    if parts.scheme == "file":
        return True
    port = parts.port or (443 if parts.scheme == "https" else 80)
    try:
        with socket.create_connection((parts.hostname or "", port), timeout=timeout):
            return True
    except OSError:
        return False


def blocked_reason(wf: WeightFile) -> str | None:
    """Why ``wf`` cannot be downloaded now: offline mode, or its host does not answer; None when it can be tried."""
    reason = offline_reason(wf)
    if reason:
        return reason
    url = source_url(wf)
    if not reachable(url):
        from urllib.parse import urlsplit

        return f"{urlsplit(url).hostname} cannot be reached: no network?"
    return None


def notice(files: Sequence[WeightFile]) -> str | None:
    """``weights not cached; will download about 5 GB from ... on first use`` for the missing
    ones of ``files`` (None when all are there)."""
    missing = [wf for wf in files if not check(wf).usable]
    if not missing:
        return None
    if len(missing) == 1:
        wf = missing[0]
        return f"weights not cached; will download {about(wf.size)} from {describe_source(wf)} on first use"
    where = "; ".join(f"{wf.filename} from {describe_source(wf)}" for wf in missing)
    return f"weights not cached; will download {about(sum(wf.size or 0 for wf in missing))} ({where}) on first use"


# -------------------------------------------------------------------------------- downloads
@contextmanager
def _exclusive(path: Path) -> Iterator[None]:
    """One downloader of ``path`` at a time across processes (``<file>.lock``, fcntl where there is one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.with_name(path.name + ".lock")
    with open(lock, "a+") as fh:
        try:
            import fcntl

            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        except ImportError:  # pragma: no cover - Windows: no cross-process lock
            pass
        yield


def _content_range(header: str | None) -> tuple[int | None, int | None]:
    """(first byte, total) of a ``Content-Range: bytes a-b/N`` (or ``bytes */N``) header."""
    m = re.match(r"\s*bytes\s+(?:(\d+)-\d+|\*)/(\d+|\*)", header or "")
    if not m:
        return None, None
    return (int(m.group(1)) if m.group(1) else None), (int(m.group(2)) if m.group(2) != "*" else None)


def _sized(wf: WeightFile, received: int, url: str, part: Path) -> None:
    """Refuse a complete-looking transfer far smaller than ``wf``'s declared size (an error page);
    the declared size is the official source's, so a mirror (``VGGTFACE_MODELS_URL_<NAME>``) is
    held to its own Content-Length only."""
    if wf.size and not override_url(wf) and received < MIN_FRACTION * wf.size:
        part.unlink(missing_ok=True)
        raise UserError(
            f"The download of {wf.filename} from {url} gave {received} bytes where {about(wf.size)} were expected "
            f"(an error page?); nothing was kept: try again later, or fetch it by hand with `{manual_command(wf)}` "
            f"and put it at {file_path(wf)}."
        )


def _finish(wf: WeightFile, part: Path, dest: Path, sha: str, source: str) -> Path:
    """Check the completed ``part`` against the pinned sha256, move it to ``dest``, record its sha256."""
    if wf.sha256 and sha != wf.sha256:
        part.unlink(missing_ok=True)
        raise UserError(
            f"The downloaded {wf.purpose} file {wf.filename} has sha256 {sha[:12]}..., expected {wf.sha256[:12]}... "
            f"(from {source}); it was not kept: check the source (or {url_variable(wf)}) and try again."
        )
    os.replace(part, dest)
    write_record(dest, sha, source)
    return dest


def fetch_url(wf: WeightFile, url: str, dest: Path, timeout: float = 30.0, _again: bool = True) -> Path:
    """Download ``url`` to ``dest`` through ``dest.part``, resuming a partial one (see the module doc)."""
    import http.client
    import urllib.error
    import urllib.request

    part = dest.with_name(dest.name + ".part")
    have = part.stat().st_size if part.is_file() else 0
    headers = {"User-Agent": f"vggtface/{__version__}"}
    if have:
        headers["Range"] = f"bytes={have}-"
    keep = f"the partial file {part} is kept: run the command again to resume"
    try:
        resp = urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout)
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and have:  # nothing after the bytes we have: complete, or a different file
            _, total = _content_range(exc.headers.get("Content-Range"))
            if total == have:
                _sized(wf, have, url, part)
                return _finish(wf, part, dest, sha256_of(part), url)
            part.unlink(missing_ok=True)
            if _again:
                return fetch_url(wf, url, dest, timeout, _again=False)
        raise UserError(
            f"Could not download {wf.filename} from {url} (HTTP {exc.code} {exc.reason}); fetch it by hand "
            f"with `{manual_command(wf)}` and put it at {dest}."
        ) from None
    except (urllib.error.URLError, OSError, http.client.HTTPException, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        kept = f"; {keep}" if have else ""
        raise UserError(f"Could not download {wf.filename} from {url} ({reason}){kept}.") from None
    with resp:
        length = resp.headers.get("Content-Length")
        if resp.status == 206:
            start, total = _content_range(resp.headers.get("Content-Range"))
            if start != have:  # not the range we asked for: start again from byte 0
                resp.close()
                part.unlink(missing_ok=True)
                if _again:
                    return fetch_url(wf, url, dest, timeout, _again=False)
                raise UserError(
                    f"The server of {url} answered a resumed download with the wrong bytes; delete {part} and "
                    "try again."
                )
        else:  # 200: the whole file (a server that ignores Range sends it all again)
            have = 0
            total = int(length) if length and length.isdigit() else None
        h = hashlib.sha256()
        if have:
            with open(part, "rb") as fh:
                for block in iter(lambda: fh.read(CHUNK), b""):
                    h.update(block)
        done = have
        with open(part, "ab" if have else "wb") as out:
            try:
                for chunk in byte_progress(iter(lambda: resp.read(CHUNK), b""), f"{wf.filename}", total, have):
                    out.write(chunk)
                    h.update(chunk)
                    done += len(chunk)
            except (OSError, http.client.HTTPException) as exc:
                raise UserError(
                    f"The download of {wf.filename} from {url} stopped after {done} of "
                    f"{total if total is not None else '?'} bytes ({type(exc).__name__}); {keep}."
                ) from None
    if total is not None and done != total:
        raise UserError(f"The download of {wf.filename} from {url} stopped after {done} of {total} bytes; {keep}.")
    _sized(wf, done, url, part)
    return _finish(wf, part, dest, h.hexdigest(), url)


def fetch_gdrive(wf: WeightFile, dest: Path) -> Path:
    """Download a Google Drive file with gdown into ``dest.part`` (resumed by gdown), then check and move it."""
    try:
        import gdown
    except ImportError:
        raise UserError(
            f"Downloading {wf.filename} from Google Drive needs gdown: run `pip install gdown` (or `pip install "
            f"'vggtface[models]'`), or fetch it by hand from {source_url(wf)} and put it at {dest}."
        ) from None
    part = dest.with_name(dest.name + ".part")
    url = source_url(wf)
    manual = f"open {url} in a browser, save the file and put it at {dest}"
    try:
        out = gdown.download(url=url, output=str(part), quiet=not enabled(), resume=True)
    except Exception as exc:  # gdown's FileURLRetrievalError (quota, permissions), requests' network errors
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(
            f"Could not download {wf.filename} from Google Drive ({first[:200]}); partial data is kept "
            f"for a retry, or {manual}."
        ) from None
    if not out or not part.is_file():
        raise UserError(
            f"gdown did not finish {wf.filename} (several partial files beside {part}?); delete them and "
            f"try again, or {manual}."
        )
    _sized(wf, part.stat().st_size, url, part)
    return _finish(wf, part, dest, sha256_of(part), url)


def fetch_hub(wf: WeightFile) -> Path:
    """Download a hub file into huggingface_hub's cache; its blob is checked against the hub's sha256."""
    try:
        from huggingface_hub import hf_hub_download
    except ImportError:  # pragma: no cover - a declared dependency
        raise UserError("huggingface_hub is not installed: run `pip install huggingface-hub`.") from None
    try:
        got = Path(hf_hub_download(wf.hub_repo, wf.hub_filename, revision=wf.hub_revision or None))
    except Exception as exc:  # gated repositories, network and HTTP errors of any kind
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(
            f"Could not download {wf.hub_filename} from {describe_source(wf)} ({type(exc).__name__}: "
            f"{first[:200]}); fetch it with `{manual_command(wf)}` (`huggingface-cli login` first for a "
            f"gated repository){', or set ' + wf.local_param + '=/path/to/' + wf.filename if wf.local_param else ''}."
        ) from None
    expected = _hub_blob_sha(got)
    if expected and sha256_of(got) != expected:
        raise UserError(
            f"The hub file {got} does not match its sha256 {expected[:12]}...: delete {got.resolve()} and "
            f"run `vggtface models download {wf.group}` again."
        )
    return got


def download(wf: WeightFile, echo: Echo | None = None, replace: bool = False) -> Path:
    """Make ``wf`` present and checked, downloading it when needed; its path. ``replace``: a file
    that fails its checksum is deleted and fetched again (else that is a UserError)."""
    reason = offline_reason(wf)
    state = check(wf)
    if state.usable:
        return state.path
    if reason:
        raise UserError(capitalised(refusal(wf, reason)))
    dest = file_path(wf)
    with _exclusive(dest if wf.source != "hub" else user_cache_dir() / "models" / "hub" / wf.name):
        state = check(wf)
        if state.usable:
            return state.path
        if state.status in ("checksum mismatch", "too small"):
            if not replace:
                raise UserError(mismatch_sentence(state))
            state.path.unlink()
        if echo is not None:
            echo(
                f"Downloading the {wf.purpose} file {wf.filename} ({about(wf.size)}) from {describe_source(wf)} "
                f"to {dest}"
            )
        if wf.source == "hub":
            return fetch_hub(wf)
        if override_url(wf) or wf.source == "url":
            return fetch_url(wf, source_url(wf), dest)
        return fetch_gdrive(wf, dest)


@dataclass
class Plan:
    """What a run must do about its weight files before the first stage."""

    fetch: list[WeightFile]
    """Missing and downloadable now."""
    problems: list[str]
    """Sentences: missing and not downloadable (required files), or failing their checksum."""
    skipped: list[tuple[WeightFile, str]]
    """Optional files missing and not downloadable, with the reason (the plugin falls back)."""


def plan(files: Iterable[WeightFile]) -> Plan:
    """Sort ``files`` into present (checked, recorded on first use), to fetch, and problems; cheap
    unless a file must be hashed (its first use, or its size or time changed)."""
    out = Plan([], [], [])
    seen: set[str] = set()
    for wf in files:
        if wf.name in seen or wf.unused:  # an unused file (its package is missing) is never fetched by a run
            continue
        seen.add(wf.name)
        state = trust(wf)
        if state.usable:
            continue
        if state.status in ("checksum mismatch", "too small"):
            out.problems.append(mismatch_sentence(state))
            continue
        why = blocked_reason(wf)
        if why is None:
            out.fetch.append(wf)
        elif wf.optional:
            out.skipped.append((wf, why))
        else:
            out.problems.append(refusal(wf, why))
    return out


def fetch_all(files: Sequence[WeightFile], echo: Echo | None = None) -> list[Path]:
    """Download ``files`` in turn, saying first what and how big (one line, then one per file)."""
    if not files:
        return []
    if echo is not None and len(files) > 1:
        echo(f"Downloading {len(files)} model files, {about(sum(wf.size or 0 for wf in files))} in all:")
    return [download(wf, echo) for wf in files]
