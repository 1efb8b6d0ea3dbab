"""Read Pixel3DMM weights safely: a Lightning ``.ckpt`` or our ``.safetensors``, as (config, state dict).

A Lightning checkpoint is a torch pickle. It is read with ``torch.load(weights_only=True)``,
whose unpickler builds only tensors, containers and the globals on an allow-list. The stored
config (``hyper_parameters['cfg']``, an omegaconf ``DictConfig``) needs the omegaconf node
classes: they are allow-listed under their pickled names but mapped to the small stand-in
classes below, which only keep the state the pickle hands them; :func:`plain_config` turns
that into plain dicts and lists. So reading a checkpoint needs no omegaconf and never runs
code from the file: an object outside the list (a ``__reduce__`` that would call ``os.system``,
say) stops the load with a :class:`UserError` before anything of it runs. Full unpickling
(``weights_only=False``, which needs omegaconf and runs whatever the file says) happens only
when the caller passes ``trust=True`` (``uv.trust_checkpoint=true``).

A ``.safetensors`` file written by :func:`convert_to_safetensors` holds the checkpoint's
``state_dict`` tensors under their checkpoint names and the config as JSON in the metadata
(``pixel3dmm_config``); a safetensors file without that metadata needs the config given.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any, Callable, Mapping

from vggtface.errors import UserError

CONFIG_KEY = "pixel3dmm_config"
"""safetensors metadata key holding the config as JSON."""
FORMAT_KEY = "format"
FORMAT = "vggtface-pixel3dmm-uv"


class _Stored:
    """Stand-in for an allow-listed omegaconf class: keeps the pickled state, runs nothing."""

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _StoredDict(_Stored):
    """Stand-in for ``omegaconf.DictConfig`` (its content: key -> node)."""


class _StoredList(_Stored):
    """Stand-in for ``omegaconf.ListConfig`` (its content: a list of nodes)."""


class _StoredValue(_Stored):
    """Stand-in for an omegaconf value node (``_val`` holds the value)."""


class _StoredMetadata(_Stored):
    """Stand-in for omegaconf's node metadata (types, flags; not part of the config's values)."""


class _TypeName:
    """Stand-in for a type named in omegaconf metadata (``typing.Any``)."""

    def __init__(self, name: str):
        self.name = name

    def __repr__(self) -> str:
        return self.name


def _no_cache(*_args: Any) -> dict:
    """Stand-in for ``collections.defaultdict(dict)``, omegaconf's empty resolver cache."""
    return {}


_VALUE_NODES = ("AnyNode", "StringNode", "IntegerNode", "FloatNode", "BooleanNode", "BytesNode", "PathNode")


def allow_list() -> list[tuple[Any, str]]:
    """(stand-in, pickled name) pairs for ``torch.serialization.safe_globals``: the omegaconf
    classes a Lightning checkpoint's config pickles, and the builtin types its metadata names."""
    pairs: list[tuple[Any, str]] = [
        (_StoredDict, "omegaconf.dictconfig.DictConfig"),
        (_StoredList, "omegaconf.listconfig.ListConfig"),
        (_StoredMetadata, "omegaconf.base.ContainerMetadata"),
        (_StoredMetadata, "omegaconf.base.Metadata"),
        (_TypeName("typing.Any"), "typing.Any"),
        (_no_cache, "collections.defaultdict"),
        (dict, "builtins.dict"),
        (list, "builtins.list"),
        (int, "builtins.int"),
        (float, "builtins.float"),
        (str, "builtins.str"),
        (bool, "builtins.bool"),
    ]
    pairs += [(_StoredValue, f"omegaconf.nodes.{name}") for name in _VALUE_NODES]
    return pairs


def plain_config(obj: Any) -> Any:
    """A config as plain JSON-able dicts, lists and values: from the stand-ins, from real
    omegaconf objects (a trusted full unpickle) or from plain containers."""
    if isinstance(obj, _StoredDict):
        content = obj.state.get("_content") if isinstance(obj.state, dict) else None
        return {str(k): plain_config(v) for k, v in content.items()} if isinstance(content, dict) else content
    if isinstance(obj, _StoredList):
        content = obj.state.get("_content") if isinstance(obj.state, dict) else None
        return [plain_config(v) for v in content] if isinstance(content, list) else content
    if isinstance(obj, _StoredValue):
        return plain_config(obj.state.get("_val") if isinstance(obj.state, dict) else None)
    if type(obj).__module__.startswith("omegaconf"):
        from omegaconf import OmegaConf  # only reached after a trusted full unpickle, which needed omegaconf

        return OmegaConf.to_container(obj, resolve=True)
    if isinstance(obj, Mapping):
        return {str(k): plain_config(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain_config(v) for v in obj]
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)


_INTERPOLATION = re.compile(r"\$\{([^${}:]*)\}")


def _lookup(root: Any, parents: list, ref: str) -> Any:
    """The value an omegaconf reference names: absolute ``a.b`` or relative ``.a`` / ``..a``."""
    if ref.startswith("."):
        ups = len(ref) - len(ref.lstrip("."))
        node, keys = (parents[-ups] if ups <= len(parents) else root), ref.lstrip(".")
    else:
        node, keys = root, ref
    for key in filter(None, keys.split(".")):
        node = node[int(key)] if isinstance(node, list) else node[key]
    return node


def resolve_interpolations(cfg: Any, root: Any = None, parents: list | None = None, depth: int = 0) -> Any:
    """``cfg`` with omegaconf's plain references (``${n_views}``, ``logs/${exp_name}``, ``${.x}``)
    replaced by their values; a reference that cannot be found, or a resolver call
    (``${oc.env:X}``), stays as written."""
    root = cfg if root is None else root
    parents = parents or []
    if isinstance(cfg, dict):
        return {k: resolve_interpolations(v, root, parents + [cfg], depth) for k, v in cfg.items()}
    if isinstance(cfg, list):
        return [resolve_interpolations(v, root, parents + [cfg], depth) for v in cfg]
    if not isinstance(cfg, str) or "${" not in cfg or depth > 16:
        return cfg
    def value(ref: str) -> Any:
        return resolve_interpolations(_lookup(root, parents, ref), root, parents, depth + 1)

    whole = _INTERPOLATION.fullmatch(cfg)
    try:
        return value(whole.group(1)) if whole else _INTERPOLATION.sub(lambda m: str(value(m.group(1))), cfg)
    except (KeyError, IndexError, ValueError, TypeError):
        return cfg


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _refused_global(exc: BaseException) -> str | None:
    """The global a weights-only load refused, from torch's message, or None."""
    text = str(exc)
    for pattern in (r"GLOBAL ([\w.]+)", r"unrecognized function ([^\s]+)", r"but got <class '([\w.]+)'>"):
        found = re.search(pattern, text)
        if found:
            return found.group(1)
    return None


def _torch_load(path: Path, trust: bool) -> Any:
    import torch

    if trust:
        try:
            return torch.load(str(path), map_location="cpu", weights_only=False)
        except ModuleNotFoundError as exc:
            raise UserError(
                f"Fully unpickling the Pixel3DMM checkpoint {path} needs the package '{exc.name}': "
                f"`pip install {exc.name}`, or leave uv.trust_checkpoint off to read it with the allow-list."
            ) from None
        except Exception as exc:
            raise UserError(f"The Pixel3DMM checkpoint {path} cannot be read ({_first_line(exc)}).") from None
    try:
        with torch.serialization.safe_globals(allow_list()):
            return torch.load(str(path), map_location="cpu", weights_only=True, mmap=zipfile.is_zipfile(path))
    except Exception as exc:
        if "weights only" not in str(exc).lower() and not isinstance(exc, pickle.UnpicklingError):
            raise UserError(f"The Pixel3DMM checkpoint {path} cannot be read ({_first_line(exc)}).") from None
        name = _refused_global(exc)
        what = f"pickles '{name}', which is not" if name else "holds pickle data that is not"
        raise UserError(
            f"The Pixel3DMM checkpoint {path} {what} on the allow-list of plain weights and config classes, so it was "
            "not read (reading it could run code): if you trust the file, set uv.trust_checkpoint=true, or convert it "
            "once with `vggtface models convert --trust-checkpoint`."
        ) from None


def read_lightning(path: Path, trust: bool = False) -> tuple[dict, dict]:
    """(config as plain dicts, state dict) of a Lightning checkpoint; see the module docstring."""
    state = _torch_load(path, trust)
    try:
        cfg, weights = state["hyper_parameters"]["cfg"], state["state_dict"]
    except (KeyError, TypeError):
        raise UserError(
            f"The file {path} is not a Pixel3DMM Lightning checkpoint (it has no hyper_parameters.cfg and state_dict)."
        ) from None
    cfg = resolve_interpolations(plain_config(cfg))
    if not isinstance(cfg, dict):
        raise UserError(f"The config stored in the Pixel3DMM checkpoint {path} is not a mapping.")
    import torch

    return cfg, {str(k): v for k, v in weights.items() if isinstance(v, torch.Tensor)}


def read_safetensors(path: Path, config: Mapping | None = None) -> tuple[dict, dict]:
    """(config, state dict) of a safetensors file; ``config`` is used when the file stores none."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as fh:
            meta = fh.metadata() or {}
            weights = {k: fh.get_tensor(k) for k in fh.keys()}
    except Exception as exc:
        raise UserError(f"The safetensors file {path} cannot be read ({_first_line(exc)}).") from None
    if config is None:
        if CONFIG_KEY not in meta:
            raise UserError(
                f"The safetensors file {path} stores no Pixel3DMM config: write it with `vggtface models convert` "
                "from the Lightning checkpoint."
            )
        try:
            config = json.loads(meta[CONFIG_KEY])
        except ValueError as exc:
            raise UserError(f"The config stored in {path} is not valid JSON ({exc}).") from None
    if not isinstance(config, Mapping):
        raise UserError(f"The Pixel3DMM config for {path} is not a mapping.")
    return dict(config), weights


def is_safetensors(path: Path) -> bool:
    return Path(path).suffix.lower() == ".safetensors"


def read_weights(path: str | os.PathLike, trust: bool = False, config: Mapping | None = None) -> tuple[dict, dict]:
    """(config, state dict) from a ``.safetensors`` file or a Lightning checkpoint (any other name)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise UserError(f"The Pixel3DMM checkpoint {path} does not exist.")
    if is_safetensors(path):
        return read_safetensors(path, config)
    cfg, weights = read_lightning(path, trust)
    return (dict(config) if config is not None else cfg), weights


def convert_to_safetensors(
    src: str | os.PathLike,
    out: str | os.PathLike,
    trust: bool = False,
    check: Callable[[dict, dict], Any] | None = None,
) -> dict:
    """Write the weights of checkpoint ``src`` and its config (JSON metadata) to ``out``.

    ``check(cfg, weights)``, when given, runs before anything is written (it raises to refuse).
    Returns a summary: tensors, values, bytes written, and what ``check`` returned. The file is
    written beside ``out`` and renamed into place, so an interrupted conversion leaves no partial
    ``out``.
    """
    from safetensors.torch import save_file

    out = Path(out).expanduser()
    if not is_safetensors(out):
        raise UserError(f"The output {out} must end in .safetensors.")
    cfg, weights = read_weights(src, trust)
    checked = check(cfg, weights) if check is not None else None
    seen: set[int] = set()
    tensors = {}
    for key, value in weights.items():
        t = value.detach().contiguous()
        ptr = t.untyped_storage().data_ptr() if t.numel() else 0
        if ptr and ptr in seen:  # safetensors refuses tensors that share memory
            t = t.clone()
        seen.add(ptr)
        tensors[key] = t
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    save_file(tensors, str(partial), metadata={FORMAT_KEY: FORMAT, CONFIG_KEY: json.dumps(cfg, sort_keys=True)})
    os.replace(partial, out)
    return {
        "tensors": len(tensors),
        "values": sum(t.numel() for t in tensors.values()),
        "bytes": out.stat().st_size,
        "checked": checked,
    }
