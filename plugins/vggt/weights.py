"""Finding, checking and loading VGGT checkpoints by their official parameter names.

Sources: the Hugging Face hub (through huggingface_hub's cache) or a local ``.safetensors`` /
``.pt`` file. Only the tensors of the modules that were built are read: safetensors files are
opened lazily and read tensor by tensor; ``.pt`` files are opened with
``torch.load(weights_only=True, mmap=True)`` so unread tensors stay on disk. Every problem is
reported as a :class:`~vggtface.plugin.UserError` naming the file and the fix.
"""

from __future__ import annotations

import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Mapping

from vggtface.identity import file_sha256
from vggtface.errors import UserError
from vggtface.plugin import WeightFile

if TYPE_CHECKING:  # pragma: no cover
    import torch

DEFAULT_REPO = "facebook/VGGT-1B"
COMMERCIAL_REPO = "facebook/VGGT-1B-Commercial"
HUB_REPOS: dict[str, dict[str, str]] = {
    DEFAULT_REPO: {
        # A commit of the hub repository (the one many public projects pin for model.pt).
        "revision": "860abec7937da0a4c03c41d3c269c366e82abdf9",
        "licence": "CC BY-NC 4.0 (non-commercial use only)",
    },
    COMMERCIAL_REPO: {
        # No commit hash known to us: the branch is used, and the resolved commit found in the
        # local cache enters the fingerprint.
        "revision": "main",
        "licence": "VGGT License (commercial use allowed, military use excluded; gated: request access on the hub)",
    },
}
DOWNLOAD_GB = {"model.safetensors": 5.0, "model.pt": 5.0}
"""Approximate sizes of the hub checkpoints of VGGT-1B (both repositories), in GB."""


def hub_endpoint() -> str:
    """The hub's base URL (``HF_ENDPOINT``, as huggingface_hub reads it, else huggingface.co)."""
    return (os.environ.get("HF_ENDPOINT") or "https://huggingface.co").rstrip("/")


def hub_reachable(timeout: float = 1.0) -> bool:
    """Whether a TCP connection to the hub's host opens within ``timeout`` seconds: a quick
    probe, so that a machine without network fails in a second instead of after
    huggingface_hub's retries."""
    import socket
    from urllib.parse import urlsplit

    url = urlsplit(hub_endpoint())
    port = url.port or (443 if url.scheme == "https" else 80)
    try:
        with socket.create_connection((url.hostname or "", port), timeout=timeout):
            return True
    except OSError:
        return False


CHECKPOINT_SUFFIXES = (".safetensors", ".pt", ".pth", ".bin", ".ckpt")


@dataclass(frozen=True)
class WeightsSource:
    """Where the weights come from: a hub file (repo, revision, filename) or a local path."""

    repo: str | None = None
    revision: str | None = None
    filename: str | None = None
    path: Path | None = None

    @property
    def is_hub(self) -> bool:
        return self.path is None

    def describe(self) -> str:
        if self.path is not None:
            return str(self.path)
        return f"{self.repo}@{self.revision}/{self.filename}"

    def download_hint(self) -> str:
        """The command that puts the hub file into the cache by hand."""
        rev = f" --revision {self.revision}" if self.revision and self.revision != "main" else ""
        return f"huggingface-cli download {self.repo} {self.filename}{rev}"


def hub_source(
    repo: str = DEFAULT_REPO, revision: str | None = None, filename: str = "model.safetensors"
) -> WeightsSource:
    if repo not in HUB_REPOS:
        raise UserError(f"Unknown VGGT hub repository '{repo}': use one of {', '.join(HUB_REPOS)}.")
    return WeightsSource(repo=repo, revision=revision or HUB_REPOS[repo]["revision"], filename=filename)


def weight_file(source: WeightsSource) -> WeightFile:
    """The hub file of ``source`` as the runner and ``vggtface models`` see it (kept in huggingface_hub's cache)."""
    size = DOWNLOAD_GB.get(source.filename or "")
    return WeightFile(
        name="vggt-1b-commercial" if source.repo == COMMERCIAL_REPO else "vggt-1b",
        group="vggt",
        purpose="VGGT-1B network" + (" (commercial licence)" if source.repo == COMMERCIAL_REPO else ""),
        licence=HUB_REPOS[source.repo or DEFAULT_REPO]["licence"],
        hub_repo=source.repo or DEFAULT_REPO,
        hub_revision=source.revision or "main",
        hub_filename=source.filename or "model.safetensors",
        size=int(size * 1e9) if size else None,
        local_param="geometry.weights",
    )


def local_source(path: str | os.PathLike) -> WeightsSource:
    p = Path(path).expanduser()
    if p.suffix.lower() not in CHECKPOINT_SUFFIXES:
        raise UserError(
            f"VGGT weights file {p} has an unknown type: give a .safetensors or .pt checkpoint (parameter 'weights')."
        )
    return WeightsSource(path=p)


def cached_hub_file(source: WeightsSource, cache_dir: str | None = None) -> Path | None:
    """The hub file's path in the local cache, or None when it is not there (no network)."""
    from huggingface_hub import try_to_load_from_cache

    found = try_to_load_from_cache(source.repo, source.filename, cache_dir=cache_dir, revision=source.revision)
    return Path(found) if isinstance(found, str) and os.path.exists(found) else None


def fetch_hub_file(source: WeightsSource, cache_dir: str | None = None) -> Path:
    """Download (or find in the cache) the hub file; a clear UserError when that fails."""
    try:
        from huggingface_hub import hf_hub_download
        from huggingface_hub.errors import (
            EntryNotFoundError,
            GatedRepoError,
            LocalEntryNotFoundError,
            RepositoryNotFoundError,
            RevisionNotFoundError,
        )
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise UserError("huggingface_hub is not installed: run `pip install huggingface-hub`.") from exc
    manual = (
        f"download it by hand with `{source.download_hint()}` on a machine with network access "
        f"(then copy the Hugging Face cache) or pass a local file as weights=/path/to/{source.filename}"
    )
    try:
        return Path(hf_hub_download(source.repo, source.filename, revision=source.revision, cache_dir=cache_dir))
    except GatedRepoError as exc:
        raise UserError(
            f"VGGT weights {source.describe()} are gated: request access on https://huggingface.co/{source.repo}, "
            f"log in with `huggingface-cli login`, or {manual}."
        ) from exc
    except LocalEntryNotFoundError as exc:  # before EntryNotFoundError, its base class
        raise UserError(
            f"VGGT weights {source.describe()} are not in the Hugging Face cache and cannot be downloaded "
            f"(offline or no network): {manual}."
        ) from exc
    except (RepositoryNotFoundError, RevisionNotFoundError, EntryNotFoundError) as exc:
        raise UserError(
            f"VGGT weights {source.describe()} do not exist on the hub ({type(exc).__name__}): check the parameters "
            "'hub_repo', 'revision' and 'filename'."
        ) from exc
    except Exception as exc:  # network and HTTP errors (httpx, requests) of any kind
        raise UserError(f"Could not download VGGT weights {source.describe()} ({exc}): {manual}.") from exc


def resolve_file(source: WeightsSource) -> Path:
    """The local checkpoint file of a source, downloading hub files when needed."""
    if source.path is None:
        return fetch_hub_file(source)
    if not source.path.is_file():
        raise UserError(
            f"VGGT weights file {source.path} does not exist: fix the parameter 'weights' or download the released "
            f"model with `huggingface-cli download {DEFAULT_REPO} model.safetensors`."
        )
    return source.path


def source_identity(source: WeightsSource) -> str:
    """A string that changes whenever the weights would: hub repo + commit + filename, or the
    local file's sha256 and size."""
    if source.path is not None:
        p = resolve_file(source)
        return f"sha256:{file_sha256(p)} size:{p.stat().st_size}"
    revision = source.revision
    cached = None
    try:
        cached = cached_hub_file(source)
    except Exception:  # the cache lookup is best-effort only
        cached = None
    if cached is not None and cached.parent.parent.name == "snapshots":
        revision = cached.parent.name  # the commit the branch resolved to
    return f"hf:{source.repo}@{revision}/{source.filename}"


def _open_pt(path: Path) -> Mapping[str, "torch.Tensor"]:
    import torch

    try:
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        except RuntimeError:
            obj = torch.load(path, map_location="cpu", weights_only=True)  # legacy (non-zip) format
    except pickle.UnpicklingError as exc:
        raise UserError(
            f"VGGT weights file {path} is not a plain tensor checkpoint (torch.load with weights_only=True refused "
            "it): "
            "use the official model.pt or model.safetensors."
        ) from exc
    except Exception as exc:
        raise UserError(f"VGGT weights file {path} could not be read as a PyTorch checkpoint ({exc}).") from exc
    if isinstance(obj, Mapping) and not any(isinstance(v, torch.Tensor) for v in obj.values()):
        for key in ("state_dict", "model"):
            if isinstance(obj.get(key), Mapping):
                obj = obj[key]
                break
    if not isinstance(obj, Mapping):
        raise UserError(f"VGGT weights file {path} does not hold a state dict (found {type(obj).__name__}).")
    return obj


class _Reader:
    """Uniform lazy access to the tensors of a checkpoint file."""

    def __init__(self, path: Path):
        self.path = path
        self._st = None
        self._pt: Mapping[str, "torch.Tensor"] | None = None
        if path.suffix.lower() == ".safetensors":
            self.reopen()
        else:
            self._pt = _open_pt(path)

    def reopen(self) -> None:
        """(Re)map a safetensors file: dropping the old mapping releases the pages read so far,
        so converting dtypes does not hold the whole file resident."""
        from safetensors import safe_open

        self._st = None
        try:
            self._st = safe_open(str(self.path), framework="pt", device="cpu")
        except Exception as exc:
            raise UserError(f"VGGT weights file {self.path} is not a valid safetensors file ({exc}).") from exc

    @property
    def is_safetensors(self) -> bool:
        return self._st is not None

    def keys(self) -> list[str]:
        return list(self._st.keys()) if self._st is not None else list(self._pt.keys())

    def shape(self, key: str) -> tuple[int, ...]:
        if self._st is not None:
            return tuple(self._st.get_slice(key).get_shape())
        return tuple(self._pt[key].shape)

    def tensor(self, key: str) -> "torch.Tensor":
        return self._st.get_tensor(key) if self._st is not None else self._pt[key]


def _listing(names: Iterable[str], limit: int = 5) -> str:
    names = sorted(names)
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def read_state_dict(
    path: str | os.PathLike,
    expected: Mapping[str, tuple[int, ...]],
    prefixes: Iterable[str],
    dtype: "torch.dtype | None" = None,
) -> dict[str, "torch.Tensor"]:
    """Read exactly the ``expected`` tensors (name -> shape) from a checkpoint.

    Strict for the built modules: a missing name, a name under one of ``prefixes`` that the
    model does not have (e.g. a renamed key), or a wrong shape raises a UserError naming the
    file and the first offending names. Tensors of other modules are never read.
    """
    reader = _Reader(Path(path))
    names = reader.keys()
    present = set(names)
    prefixes = tuple(prefixes)
    missing = [k for k in expected if k not in present]
    unexpected = [k for k in names if k.startswith(prefixes) and k not in expected]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing parameter(s) ({_listing(missing)})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected parameter(s) ({_listing(unexpected)})")
        raise UserError(
            f"VGGT weights file {path} does not match the network: {' and '.join(parts)}; check the parameter "
            "'preset' or use an official VGGT checkpoint."
        )
    wrong = [
        f"{k} is {list(reader.shape(k))}, expected {list(shape)}"
        for k, shape in expected.items()
        if tuple(reader.shape(k)) != tuple(shape)
    ]
    if wrong:
        raise UserError(
            f"VGGT weights file {path} has wrong tensor shapes for this network ({_listing(wrong, 3)}); check the "
            "parameter 'preset'."
        )
    out = {}
    copies_only, since_open = True, 0  # tensors kept as read may view the mapping: never unmap then
    for k in expected:
        if reader.is_safetensors and copies_only and since_open >= 64:
            reader.reopen()
            since_open = 0
        t = reader.tensor(k)
        converted = dtype is not None and t.is_floating_point() and t.dtype != dtype
        out[k] = t.to(dtype) if converted else t
        copies_only = copies_only and converted
        since_open += 1
        del t
    return out


def load_into(
    model: "torch.nn.Module", path: str | os.PathLike, dtype: "torch.dtype | None" = None
) -> "torch.nn.Module":
    """Assign the checkpoint's tensors to a (meta-built) model, strictly by name."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    prefixes = sorted({k.split(".", 1)[0] + "." for k in expected})
    state = read_state_dict(path, expected, prefixes, dtype)
    model.load_state_dict(state, strict=True, assign=True)
    return model
