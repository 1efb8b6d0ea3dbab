"""Workspace and artifacts: one zarr v3 store per stage run, content-addressed by fingerprint.

Layout (any fsspec URL or a local directory)::

    <ws>/<stage>/<fingerprint>.zarr          a complete artifact (group attrs ``complete: true``)
    <ws>/<stage>/<fingerprint>.zarr/files/   files beside the arrays (mesh.ply, cameras/...)
    <ws>/<stage>/current.json                the run in use for that stage
    <ws>/<stage>/.tmp-<fingerprint>-<id>.zarr  a run in progress (never read)
    <ws>/.vggtface.lock                      held by the one writer

A store is built under a temporary name and renamed into place only after every array and
file is written and ``complete: true`` is the last attribute set, so an interrupted run (even
SIGKILL) leaves nothing a later run will trust.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import time
import uuid
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import numpy as np

from vggtface.errors import UserError
from vggtface.geometry import unproject_depths
from vggtface.plugin import Result

LOCK_NAME = ".vggtface.lock"
DAMAGED_NAME = "damaged.json"
"""Written inside a store by ``vggtface verify`` when its contents fail their checksums: the
runner then treats the store as damaged (recomputes it) instead of serving it as cached."""
_FINGERPRINT_CHARS = frozenset("0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ_-")


def is_fingerprint(value: Any) -> bool:
    """True for a string that can name a store: 1 to 64 letters, digits, ``-`` or ``_`` (the
    runner writes 16 hex digits; hand-made stores in tests use short names). Nothing else is
    joined into a store path, so a crafted ``current.json`` (``../../x``) cannot point outside."""
    return isinstance(value, str) and 0 < len(value) <= 64 and set(value) <= _FINGERPRINT_CHARS


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def to_jsonable(value: Any) -> Any:
    """Round-trip through JSON so attrs hold plain lists/dicts/numbers only."""
    return json.loads(json.dumps(value, default=_json_default))


CHUNK_BYTES = 1 << 20
"""Target chunk size: arrays are chunked along axis 0 only, as many rows per chunk as fit in
about 1 MiB (one per view for image-like [V,h,w,...] arrays; a 2048 x 2048 x 3 texture in
13 chunks, not 2048 chunk files of 6 KB)."""

DERIVED: dict[str, dict[str, tuple[tuple[str, ...], Callable[..., np.ndarray]]]] = {
    "geometry": {"points": (("depth", "intrinsic", "extrinsic"), unproject_depths)},
}
"""Arrays the store recomputes on read instead of storing: stage -> array -> (the arrays it
is computed from, the function). A plugin still returns the array; the store checks at
write time that it equals the recomputation to float32 round-off (4 ulps of the largest
value) and then records only its checksum (``integrity.arrays[name].derived``). An array
that differs more (VGGT's point head, an imported point map, masked pixels) is stored."""


def _chunks(arr: np.ndarray) -> tuple[int, ...]:
    """Chunks along axis 0 of about :data:`CHUNK_BYTES` (whole rows), one chunk for small arrays."""
    shape = tuple(max(1, s) for s in arr.shape)
    if not shape:
        return (1,)
    row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * arr.dtype.itemsize
    rows = max(1, min(shape[0], CHUNK_BYTES // max(1, row_bytes)))
    return (rows,) + shape[1:]


def _compressors(arr: np.ndarray):
    """The codec of an array: integers and bools the zarr default (zstd level 0, smallest on
    images and masks); floats Blosc lz4 level 5 with a byte shuffle, bit-shuffled for
    interleaved vector maps (a trailing axis of 2 or 3: UV maps, point maps). Chosen on the
    store costs ``vggtface bench pipeline`` prints (the figures: the benchmark notes)."""
    if arr.dtype.kind != "f" or arr.size * arr.dtype.itemsize < 4096:
        return "auto"
    from zarr.codecs import BloscCodec

    shuffle = "bitshuffle" if arr.ndim >= 2 and arr.shape[-1] in (2, 3) and arr.size >= (1 << 16) else "shuffle"
    return BloscCodec(cname="lz4", clevel=5, shuffle=shuffle)


def _derivation(
    stage: str, name: str, arrays: dict[str, np.ndarray], claimed: bool = False
) -> tuple[np.ndarray, float] | None:
    """(the recomputed array, its largest deviation) when ``arrays[name]`` of ``stage`` can be
    recomputed on read from the other arrays to float32 round-off; else None. ``claimed``: the
    plugin computed it by the rule from these arrays (``Result.derived``), so it is not recomputed."""
    rule = DERIVED.get(stage, {}).get(name)
    if rule is None or name not in arrays or not all(d in arrays for d in rule[0]):
        return None
    value = np.asarray(arrays[name])
    if claimed:
        return value, 0.0
    try:
        again = np.asarray(rule[1](*(arrays[d] for d in rule[0])))
    except (ValueError, IndexError, TypeError):  # shapes the rule does not take: store the array
        return None
    if again.shape != value.shape or again.dtype != value.dtype or not value.size:
        return None
    if np.array_equal(value, again):
        return again, 0.0
    deviation = float(np.max(np.abs(value - again)))  # NaN anywhere: NaN, never within the bound
    bound = 4.0 * float(np.spacing(value.dtype.type(max(abs(again.min()), abs(again.max())))))
    return (again, deviation) if deviation <= bound else None


def crc32c(data: bytes | memoryview | np.ndarray) -> str:
    """``crc32c:<8 hex>`` of raw bytes or of an array's C-order bytes (hardware CRC, GB/s)."""
    import google_crc32c

    if isinstance(data, np.ndarray):
        arr = np.ascontiguousarray(data)
        data = memoryview(arr).cast("B") if arr.size else b""
    return f"crc32c:{google_crc32c.value(data):08x}"


class ArtifactDamaged(UserError):
    """A complete store whose arrays or files no longer match the checksums of its commit."""

    def __init__(self, stage: str, fingerprint: str, path: str, what: str):
        self.stage, self.fingerprint, self.what = stage, fingerprint, what
        super().__init__(
            f"The {stage} artifact {path} is damaged ({what}); it is recomputed by the next run (`vggtface verify WS` "
            "checks a whole workspace)."
        )


class Artifact:
    """Read-only view of one complete stage store.

    Stores committed by this version carry ``attrs["integrity"]``: per array a crc32c of its
    C-order bytes and the number and total size of its chunk files, per file a crc32c.
    :meth:`quick_check` compares the chunk inventory (one listing, no reads); every full
    array read (``art[name]``) and :meth:`read_file` verify the checksum and raise
    :class:`ArtifactDamaged` on a mismatch; :meth:`verify` does both for everything.
    """

    def __init__(self, workspace: "Workspace", stage: str, fingerprint: str):
        self.workspace = workspace
        self.stage = stage
        self.fingerprint = fingerprint
        self.path = workspace.store_path(stage, fingerprint)
        meta = json.loads(workspace.fs.cat_file(self.path + "/zarr.json"))
        self.attrs: dict[str, Any] = dict(meta.get("attributes", {}))
        self._opened = None

    @property
    def _group(self):
        """The zarr group, opened on first array access (a cached run never imports zarr)."""
        if self._opened is None:
            import zarr

            self._opened = zarr.open_group(self.workspace.zarr_url(self.path), mode="r")
        return self._opened

    def __repr__(self) -> str:
        return f"Artifact({self.stage}/{self.fingerprint})"

    def __contains__(self, name: str) -> bool:
        return name in self.names()

    def __getitem__(self, name: str) -> np.ndarray:
        if self._derived(name) is not None:
            return self._read_derived(name)
        try:
            node = self._group[name]
        except KeyError:
            if name in self._integrity().get("arrays", {}):
                raise self._damaged(f"array '{name}' is missing") from None
            raise UserError(
                f"The {self.stage} artifact {self.path} has no array '{name}' (it has: {', '.join(self.names())})."
            ) from None
        try:
            data = np.asarray(node[...])
        except Exception as exc:  # an unreadable chunk (truncated, wrong codec bytes)
            raise self._damaged(f"array '{name}' cannot be read: {type(exc).__name__}") from None
        expected = self._integrity().get("arrays", {}).get(name, {}).get("crc32c")
        if expected is not None and crc32c(data) != expected:
            raise self._damaged(f"array '{name}' does not match its checksum")
        return data

    def recomputed(self, name: str) -> bool:
        """True when array ``name`` is not stored but recomputed on read (see :data:`DERIVED`):
        a reader that needs only part of it may compute that part from the sources itself."""
        return self._derived(name) is not None

    def _derived(self, name: str) -> dict[str, Any] | None:
        """The integrity record of an array recomputed on read (see :data:`DERIVED`), or None."""
        rec = self._integrity().get("arrays", {}).get(name)
        return rec if isinstance(rec, dict) and rec.get("derived") else None

    def _read_derived(self, name: str) -> np.ndarray:
        rec = self._derived(name)
        rule = DERIVED.get(self.stage, {}).get(name)
        if rule is None or list(rule[0]) != list(rec.get("from", [])):
            raise self._damaged(
                f"array '{name}' is recomputed from {rec.get('from')} by a rule this version does not know"
            )
        data = np.asarray(rule[1](*(self[d] for d in rule[0])))
        if crc32c(data) != rec.get("crc32c"):
            raise self._damaged(f"array '{name}' (recomputed from {', '.join(rule[0])}) does not match its checksum")
        return data

    # integrity -----------------------------------------------------------------------------
    def _integrity(self) -> dict[str, Any]:
        value = self.attrs.get("integrity")
        return value if isinstance(value, dict) else {}

    def _damaged(self, what: str) -> ArtifactDamaged:
        return ArtifactDamaged(self.stage, self.fingerprint, self.workspace.display(self.path), what)

    def quick_check(self) -> str | None:
        """What is wrong with the chunk files (missing, added, resized), or that ``vggtface
        verify`` marked the store damaged, or None; lists the store once and reads no data.
        Stores without integrity records pass."""
        record = self._integrity()
        listing = self.workspace.fs.find(self.path, detail=True)
        marker = f"{self.path.rstrip('/')}/{DAMAGED_NAME}"
        if any(p.rstrip("/") == marker for p in listing):
            return self._marked_damaged()
        if not record:
            return None
        found = _inventory(self.workspace.fs, self.path, listing)
        for name, rec in record.get("arrays", {}).items():
            have = found.get(name, (0, 0))
            if have != (rec.get("chunks"), rec.get("bytes")):
                return (
                    f"array '{name}' has {have[0]} chunk files of {have[1]} bytes, {rec.get('chunks')} of "
                    f"{rec.get('bytes')} at commit"
                )
        for name in record.get("files", {}):
            if not self.workspace.fs.exists(f"{self.path}/files/{name}"):
                return f"file '{name}' is missing"
        return None

    def _marked_damaged(self) -> str:
        try:
            what = json.loads(self.workspace.fs.cat_file(f"{self.path}/{DAMAGED_NAME}")).get("problems")
        except (OSError, ValueError, AttributeError):
            what = None
        shown = "; ".join(what) if isinstance(what, list) and what else "its contents do not match their checksums"
        return f"`vggtface verify` found it damaged: {shown}"

    def mark_damaged(self, problems: list[str]) -> None:
        """Record in the store that its contents failed :meth:`verify`, so the next run
        recomputes it instead of serving it as cached (see :data:`DAMAGED_NAME`)."""
        self.workspace.fs.pipe_file(f"{self.path}/{DAMAGED_NAME}", json.dumps({"problems": problems}).encode())

    def verify(self) -> list[str]:
        """Every problem found by reading all arrays and files against their checksums (a mark
        left by an earlier :meth:`mark_damaged` is not one: the contents are checked again)."""
        problems: list[str] = []
        quick = self.quick_check()
        if quick and not quick.startswith("`vggtface verify`"):
            problems.append(quick)
        for name in self._integrity().get("arrays", {}):
            try:
                self[name]
            except ArtifactDamaged as exc:
                problems.append(exc.what)
        for name in self._integrity().get("files", {}):
            try:
                self.read_file(name)
            except ArtifactDamaged as exc:
                problems.append(exc.what)
        return list(dict.fromkeys(problems))

    def get(self, name: str, default: np.ndarray | None = None) -> np.ndarray | None:
        return self[name] if name in self else default

    def shape(self, name: str) -> tuple[int, ...]:
        rec = self._derived(name)
        if rec is not None:
            return tuple(int(s) for s in rec["shape"])
        return tuple(self._group[name].shape)

    def names(self) -> list[str]:
        """Every array name, sub-groups joined with ``/``, sorted."""
        import zarr

        out: list[str] = []

        def walk(group, prefix: str) -> None:
            for key, node in group.members():
                if not prefix and key == "files":
                    continue
                if isinstance(node, zarr.Array):
                    out.append(prefix + key)
                else:
                    walk(node, prefix + key + "/")

        import warnings

        with warnings.catch_warnings():  # the files/ folder beside the arrays is not a zarr node
            warnings.simplefilter("ignore")
            walk(self._group, "")
        out += [n for n in self._integrity().get("arrays", {}) if self._derived(n) is not None and n not in out]
        return sorted(out)

    def array(self, name: str):
        """The lazy ``zarr.Array`` behind ``name`` (read slices of large arrays with it); for an
        array recomputed on read, the recomputed numpy array."""
        if self._derived(name) is not None:
            return self._read_derived(name)
        return self._group[name]

    def files(self) -> list[str]:
        """Relative names of the files stored beside the arrays."""
        fs = self.workspace.fs
        base = self.path + "/files"
        if not fs.exists(base):
            return []
        return sorted(p[len(base) + 1 :] for p in fs.find(base))

    def read_file(self, name: str) -> bytes:
        expected = self._integrity().get("files", {}).get(name)
        try:
            data = self.workspace.fs.cat_file(self.path + "/files/" + name)
        except FileNotFoundError:
            if expected is not None:
                raise self._damaged(f"file '{name}' is missing") from None
            raise
        if expected is not None and crc32c(data) != expected:
            raise self._damaged(f"file '{name}' does not match its checksum")
        return data

    def file_path(self, name: str) -> str:
        """Path (local) or URL of a stored file, for users and log lines."""
        return self.workspace.display(self.path + "/files/" + name)


def _inventory(fs, store: str, listing: dict[str, Any] | None = None) -> dict[str, tuple[int, int]]:
    """Array name -> (number of chunk files, their total bytes) of a store, from one listing
    (``fs.find(store, detail=True)``, made here unless given).

    A chunk file is any file below ``<store>/<array>/c`` (zarr v3 default chunk keys); an
    array's name is the path of the folder holding its ``zarr.json``.
    """
    out: dict[str, list[int]] = {}
    base = store.rstrip("/") + "/"
    if listing is None:
        listing = fs.find(store, detail=True)
    arrays = set()
    for path, info in listing.items():
        rel = path[len(base) :] if path.startswith(base) else path
        if rel.endswith("/zarr.json"):
            arrays.add(rel[: -len("/zarr.json")])
    for path, info in listing.items():
        parts = (path[len(base) :] if path.startswith(base) else path).split("/")
        for i, part in enumerate(parts):
            head = "/".join(parts[:i])
            if part == "c" and head in arrays:
                entry = out.setdefault(head, [0, 0])
                entry[0] += 1
                entry[1] += int(info.get("size") or 0)
                break
    return {k: (v[0], v[1]) for k, v in out.items()}


class Workspace:
    """A directory or fsspec URL holding the stage stores of one capture."""

    def __init__(self, url: str | os.PathLike[str]):
        import fsspec

        url = os.fspath(url)
        self.url = url
        self.fs, root = fsspec.core.url_to_fs(url)
        self.root = root.rstrip("/") or "/"
        self.is_local = "file" in (self.fs.protocol if isinstance(self.fs.protocol, tuple) else (self.fs.protocol,))
        if self.is_local:
            self.root = os.path.abspath(self.root)
            self._check_local_path()

    def _check_local_path(self) -> None:
        """A local workspace must be a directory or not exist yet, below directories only."""
        if os.path.exists(self.root) and not os.path.isdir(self.root):
            raise UserError(f"The workspace {self.root} is a file, not a directory; give a directory path to -w.")
        parent = os.path.dirname(self.root)
        while parent and not os.path.exists(parent):
            parent = os.path.dirname(parent)
        if parent and not os.path.isdir(parent):
            raise UserError(f"The workspace {self.root} lies under the file {parent}; give a directory path to -w.")
        try:
            name_max = os.pathconf(parent or "/", "PC_NAME_MAX")
            path_max = os.pathconf(parent or "/", "PC_PATH_MAX")
        except (OSError, ValueError):
            name_max, path_max = 255, 4096
        for part in self.root.split(os.sep):
            if len(os.fsencode(part)) > name_max:
                raise UserError(
                    f"The workspace path has a folder name of {len(os.fsencode(part))} bytes ({part[:24]}...), "
                    f"longer than the {name_max} its file system allows; give -w a shorter name."
                )
        room = 120  # <stage>/<fingerprint>.zarr/<array>/c/0/0/0 and the temporary names below the root
        if len(os.fsencode(self.root)) + room > path_max:
            raise UserError(
                f"The workspace path is {len(os.fsencode(self.root))} bytes long; its stores need about {room} more "
                f"within the {path_max} its file system allows: give -w a shorter path."
            )

    def __repr__(self) -> str:
        return f"Workspace({self.url!r})"

    # paths ---------------------------------------------------------------------------------
    def display(self, path: str) -> str:
        if self.is_local:
            return path
        protocol = self.fs.protocol if isinstance(self.fs.protocol, str) else self.fs.protocol[0]
        return f"{protocol}://{path.lstrip('/')}" if protocol == "memory" else f"{protocol}://{path}"

    def zarr_url(self, path: str) -> str:
        return path if self.is_local else self.display(path)

    def stage_dir(self, stage: str) -> str:
        return f"{self.root}/{stage}"

    def store_path(self, stage: str, fingerprint: str) -> str:
        if not is_fingerprint(fingerprint):
            raise UserError(
                f"'{fingerprint}' is not a fingerprint of a {stage} store "
                f"(letters and digits, as `vggtface stage list` shows)."
            )
        return f"{self.stage_dir(stage)}/{fingerprint}.zarr"

    def exists(self) -> bool:
        return self.fs.exists(self.root)

    # reading -------------------------------------------------------------------------------
    def is_complete(self, stage: str, fingerprint: str) -> bool:
        """True only for a store whose attrs say ``complete: true``; anything else is ignored."""
        path = self.store_path(stage, fingerprint)
        meta = path + "/zarr.json"
        try:
            if not self.fs.exists(meta):
                return False
            doc = json.loads(self.fs.cat_file(meta))
        except (OSError, ValueError):
            return False
        return doc.get("attributes", {}).get("complete") is True

    def open(self, stage: str, fingerprint: str) -> Artifact:
        if not self.is_complete(stage, fingerprint):
            raise UserError(
                f"The {stage} artifact {self.display(self.store_path(stage, fingerprint))} is missing or incomplete; "
                "re-run that stage."
            )
        return Artifact(self, stage, fingerprint)

    def current_record(self, stage: str) -> dict[str, Any] | None:
        """The parsed ``<stage>/current.json`` (None when absent); a file that is not a JSON
        object naming a fingerprint raises a UserError naming it."""
        path = self.stage_dir(stage) + "/current.json"
        try:
            raw = self.fs.cat_file(path)
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            return None
        try:
            rec = json.loads(raw)
        except ValueError:
            rec = None
        if not isinstance(rec, dict) or not is_fingerprint(rec.get("fingerprint")):
            raise UserError(
                f"The file {self.display(path)} is damaged (it must be a JSON object naming a fingerprint: "
                f"letters and digits only); delete it and re-run the {stage} stage."
            )
        return rec

    def current(self, stage: str) -> Artifact | None:
        """The artifact named by ``<stage>/current.json``, if it is complete."""
        rec = self.current_record(stage)
        if rec is None or not self.is_complete(stage, rec.get("fingerprint", "")):
            return None
        return Artifact(self, stage, rec["fingerprint"])

    def runs(self, stage: str) -> list[str]:
        """Fingerprints of every complete store of ``stage``."""
        base = self.stage_dir(stage)
        if not self.fs.exists(base):
            return []
        out = []
        for entry in self.fs.ls(base, detail=False):
            name = entry.rstrip("/").rsplit("/", 1)[-1]
            if name.endswith(".zarr") and not name.startswith(".tmp-"):
                fp = name[: -len(".zarr")]
                if self.is_complete(stage, fp):
                    out.append(fp)
        return sorted(out)

    # writing -------------------------------------------------------------------------------
    def _write_text_atomic(self, path: str, text: str) -> None:
        if self.is_local:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            tmp = f"{path}.tmp-{uuid.uuid4().hex[:8]}"
            try:
                with open(tmp, "w", encoding="utf-8") as fh:
                    fh.write(text)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, path)
            except BaseException:  # a full disk, an interrupt: the old file stays, the partial one goes
                try:
                    os.remove(tmp)
                except OSError:
                    pass
                raise
        else:
            self.fs.pipe_file(path, text.encode("utf-8"))

    def set_current(self, stage: str, fingerprint: str, plugin: str, **extra: Any) -> None:
        rec = {"fingerprint": fingerprint, "plugin": plugin, "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra}
        self._write_text_atomic(self.stage_dir(stage) + "/current.json", json.dumps(rec, indent=1))

    def write_json(self, name: str, value: Any) -> None:
        self._write_text_atomic(f"{self.root}/{name}", json.dumps(to_jsonable(value), indent=1))

    def read_json(self, name: str) -> Any | None:
        try:
            return json.loads(self.fs.cat_file(f"{self.root}/{name}"))
        except (FileNotFoundError, OSError, ValueError):
            return None

    @contextmanager
    def begin(self, stage: str, fingerprint: str, attrs: dict[str, Any]) -> Iterator["PendingStore"]:
        """Open a temporary store for a stage run; it becomes visible only on ``commit``.

        The temporary store exists for the whole run (so an interrupted run is visible as a
        ``.tmp-`` entry that nothing reads); it is removed if the block raises.
        """
        import zarr

        self.fs.makedirs(self.stage_dir(stage), exist_ok=True)
        tmp = f"{self.stage_dir(stage)}/.tmp-{fingerprint}-{uuid.uuid4().hex[:8]}.zarr"
        try:  # the temporary is removed even when the interrupt lands while it is created
            group = zarr.open_group(self.zarr_url(tmp), mode="w", zarr_format=3)
            group.update_attributes(
                to_jsonable({**attrs, "complete": False})
            )  # one metadata write (attrs.update writes per key)
            yield PendingStore(self, stage, fingerprint, tmp, group)
        except BaseException:
            self._remove_temporary(tmp)
            raise

    def _remove_temporary(self, tmp: str) -> None:
        """Remove a temporary store after a failure; zarr's writer thread may still be adding
        chunks (an interrupt lands mid-write), so retry briefly, and never let the cleanup
        hide the original error: a leftover ``.tmp-`` store is never read and the next
        writer's ``clean_temporaries`` removes it."""
        for attempt in range(5):
            try:
                if self.fs.exists(tmp):
                    self.fs.rm(tmp, recursive=True)
                time.sleep(0.02 * (attempt + 1))  # a write in flight in zarr's IO thread may recreate it
                if not self.fs.exists(tmp):
                    return
            except OSError:
                time.sleep(0.05 * (attempt + 1))

    def clean_temporaries(self) -> int:
        """Remove ``.tmp-`` stores left by interrupted runs (call while holding the lock)."""
        removed = 0
        if not self.fs.exists(self.root):
            return 0
        for stage_dir in self.fs.ls(self.root, detail=False):
            if not self.fs.isdir(stage_dir):
                continue
            for entry in self.fs.ls(stage_dir, detail=False):
                name = entry.rstrip("/").rsplit("/", 1)[-1]
                if not name.startswith(".tmp-"):
                    continue
                if name.startswith(".tmp-old-") and name.endswith(".zarr"):
                    # a commit killed between its two renames: the old complete store goes back
                    final = f"{stage_dir.rstrip('/')}/{name[len('.tmp-old-') :].rsplit('-', 1)[0]}.zarr"
                    if not self.fs.exists(final):
                        self._rename(entry, final)
                        continue
                self.fs.rm(entry, recursive=True)
                removed += 1
        return removed

    def _rename(self, src: str, dst: str) -> None:
        """Move a store. Object stores (s3, gs) have no rename and no real folders (a recursive
        ``mv`` of a prefix fails there): each object is copied, the store's own ``zarr.json``
        (which says ``complete``) last, then the source is removed."""
        if self.is_local:
            os.rename(src, dst)
            return
        files = [f for f in self.fs.find(src) if f != src]
        if not files:
            self.fs.mv(src, dst)
            return
        head = src.rstrip("/") + "/zarr.json"
        target = lambda f: dst.rstrip("/") + f[len(src.rstrip("/")) :]  # noqa: E731
        body = [f for f in files if f != head]
        if body:
            self.fs.copy(body, [target(f) for f in body])  # concurrent on async file systems
        if head in files:
            self.fs.copy(head, target(head))
        self.fs.rm(src, recursive=True)

    # lock ----------------------------------------------------------------------------------
    @contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the one-writer lock of this workspace; a second writer gets a UserError."""
        path = f"{self.root}/{LOCK_NAME}"
        me = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}
        try:
            self.fs.makedirs(self.root, exist_ok=True)
            self._acquire(path, me)
        except OSError as exc:
            if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                raise UserError(
                    f"The workspace {self.display(self.root)} is not writable ({exc.strerror}); make it writable "
                    f"or give another -w (a fully cached run only reads)."
                ) from None
            if exc.errno in (errno.ENOENT, errno.ENOTDIR, errno.EINVAL, errno.EEXIST):  # /proc/x, /sys/x ...
                raise UserError(
                    f"The workspace {self.display(self.root)} cannot be created ({exc.strerror}); give -w a "
                    f"folder on a disk (not under /proc, /sys or /dev)."
                ) from None
            raise
        try:
            yield
        finally:
            try:
                self.fs.rm(path)
            except (FileNotFoundError, OSError):
                pass

    def _acquire(self, path: str, me: dict[str, Any]) -> None:
        body = json.dumps(me).encode()
        for _ in range(2):
            if self.is_local:
                try:
                    fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
                except FileExistsError:
                    pass
                else:
                    try:
                        with os.fdopen(fd, "wb") as fh:
                            fh.write(body)
                    except BaseException:  # a full disk: never leave an empty lock behind
                        os.remove(path)
                        raise
                    return
            elif not self.fs.exists(path):
                self.fs.pipe_file(path, body)
                return
            holder = self._holder(path)
            if holder == {} and not self.fs.exists(path):  # released meanwhile: try again
                continue
            if holder == {}:  # created an instant ago, its holder not written yet
                raise UserError(
                    f"Workspace {self.display(self.root)} is in use by another process; wait for it to finish, "
                    f"or delete {self.display(path)} if no vggtface process is running."
                )
            if holder is None:
                raise UserError(
                    f"The lock file {self.display(path)} of workspace {self.display(self.root)} is not one "
                    f"vggtface wrote (no process id and host in it); delete it if no vggtface process is using "
                    f"the workspace."
                )
            if self._is_stale(holder):
                self.fs.rm(path)
                continue
            raise UserError(
                f"Workspace {self.display(self.root)} is in use by process {holder['pid']} on {holder['host']}; "
                f"wait for it to finish, or delete {self.display(path)} if that process is gone."
            )
        raise UserError(f"Could not take the lock {self.display(path)}; delete it if no vggtface process is running.")

    def _holder(self, path: str) -> dict[str, Any] | None:
        """The lock's holder ``{"pid": int, "host": str, ...}``; ``{}`` for an empty file (a
        writer that has just created it); None for a file that is not a lock vggtface wrote
        (not JSON, no integer pid or no host)."""
        try:
            raw = self.fs.cat_file(path)
        except FileNotFoundError:
            return {}
        except OSError:
            return None
        if not raw.strip():
            return {}
        try:
            holder = json.loads(raw)
        except ValueError:
            return None
        if not isinstance(holder, dict):
            return None
        pid, host = holder.get("pid"), holder.get("host")
        if isinstance(pid, bool) or not isinstance(pid, int) or not isinstance(host, str) or not host:
            return None
        return holder

    @staticmethod
    def _is_stale(holder: dict[str, Any]) -> bool:
        if holder.get("host") != socket.gethostname():
            return False
        pid = int(holder["pid"])
        if pid <= 0:
            return True
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False


class PendingStore:
    """A stage store being written; :meth:`commit` makes it visible under its fingerprint."""

    def __init__(self, workspace: Workspace, stage: str, fingerprint: str, tmp: str, group):
        self.workspace = workspace
        self.stage = stage
        self.fingerprint = fingerprint
        self.tmp = tmp
        self.group = group

    def write(self, result: Result, attrs: dict[str, Any]) -> None:
        import zarr

        derived: dict[str, dict[str, Any]] = {}
        for name, value in result.arrays.items():
            arr = np.ascontiguousarray(value)
            found = _derivation(self.stage, name, result.arrays, claimed=name in result.derived)
            if found is not None:  # recomputed on read: only its checksum is stored
                again, deviation = found
                derived[name] = {
                    "derived": DERIVED[self.stage][name][1].__name__,
                    "from": list(DERIVED[self.stage][name][0]),
                    "crc32c": crc32c(again),
                    "shape": list(again.shape),
                    "dtype": str(again.dtype),
                    "max_deviation": deviation,
                    "chunks": 0,
                    "bytes": 0,
                }
                continue
            parent = self.group
            *dirs, leaf = name.split("/")
            for d in dirs:
                parent = parent.require_group(d)
            node = parent.create_array(
                leaf,
                shape=arr.shape,
                dtype=arr.dtype,
                chunks=_chunks(arr),
                compressors=_compressors(arr),
                overwrite=True,
            )
            if arr.size:
                node[...] = arr
            assert isinstance(node, zarr.Array)
        fs = self.workspace.fs
        for rel, data in result.files.items():
            target = f"{self.tmp}/files/{rel}"
            fs.makedirs(target.rsplit("/", 1)[0], exist_ok=True)
            fs.pipe_file(target, data)
        inventory = _inventory(fs, self.tmp)
        integrity = {
            "arrays": {
                name: {
                    "crc32c": crc32c(np.ascontiguousarray(value)),
                    "chunks": inventory.get(name, (0, 0))[0],
                    "bytes": inventory.get(name, (0, 0))[1],
                }
                for name, value in result.arrays.items()
                if name not in derived
            }
            | derived,
            "files": {rel: crc32c(bytes(data)) for rel, data in result.files.items()},
        }
        self.group.update_attributes(
            to_jsonable({**attrs, **result.attrs, "integrity": integrity})
        )  # one metadata write

    def commit(self) -> None:
        """Mark complete (the last attribute written), then move into place.

        An existing store of the same fingerprint (``--force``, a damaged store) is first
        renamed aside to ``.tmp-old-<fingerprint>-<id>.zarr``, so at every instant the final
        path holds the whole old store, nothing, or the whole new one; after a kill between
        the two renames the next writer's :meth:`Workspace.clean_temporaries` renames the old
        store back.
        """
        self.group.attrs["complete"] = True
        final = self.workspace.store_path(self.stage, self.fingerprint)
        fs = self.workspace.fs
        aside = None
        if fs.exists(final):
            aside = f"{self.workspace.stage_dir(self.stage)}/.tmp-old-{self.fingerprint}-{uuid.uuid4().hex[:8]}.zarr"
            self.workspace._rename(final, aside)
        self.workspace._rename(self.tmp, final)
        if aside is not None:
            fs.rm(aside, recursive=True)
