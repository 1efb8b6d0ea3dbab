"""Find and load the official Pixel3DMM UV network (package ``pixel3dmm`` and its ``uv.ckpt``).

Checkpoint: the ``checkpoint`` parameter, else ``$PIXEL3DMM_UV_CKPT``, else
``$PIXEL3DMM_CODE_BASE/pretrained_weights/uv.ckpt`` (where the official installer puts it),
else the user cache's ``models/pixel3dmm/uv.ckpt`` (``vggtface models download pixel3dmm``).

The official package reads ``PIXEL3DMM_CODE_BASE`` (its repository, for the assets it loads when
the network is built), ``PIXEL3DMM_PREPROCESSED_DATA`` and ``PIXEL3DMM_TRACKING_OUTPUT`` at import.
When they are unset, the code base is taken as the folder above ``pretrained_weights/`` of the
checkpoint and the two output folders default to a temporary folder (this adapter writes nothing
there).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import tempfile
from pathlib import Path
from typing import Any

from vggtface.errors import UserError
from vggtface.user_cache import user_cache_dir

REPO = "https://github.com/SimonGiebenhain/pixel3dmm"
INSTALL = (
    f"To fix: `pip install -e .` in a clone of {REPO}, run its install_preprocessing_pipeline.sh and set "
    "PIXEL3DMM_UV_CKPT=/path/to/uv.ckpt (or uv.checkpoint=...), or use uv=folder with the official scripts' UV maps."
)
"""The one line of what to do that follows each availability sentence."""


def cache_checkpoint() -> Path:
    """Where ``vggtface models download pixel3dmm`` keeps uv.ckpt: the user cache's models/pixel3dmm/."""
    return user_cache_dir() / "models" / "pixel3dmm" / "uv.ckpt"


def checkpoint_path(param: str = "") -> Path:
    """The checkpoint to use (it may not exist)."""
    if param:
        return Path(param).expanduser()
    if os.environ.get("PIXEL3DMM_UV_CKPT"):
        return Path(os.environ["PIXEL3DMM_UV_CKPT"]).expanduser()
    if os.environ.get("PIXEL3DMM_CODE_BASE"):
        return Path(os.environ["PIXEL3DMM_CODE_BASE"]).expanduser() / "pretrained_weights" / "uv.ckpt"
    return cache_checkpoint()


def availability(param: str = "") -> str | None:
    """Why the Pixel3DMM network cannot be loaded here, or None: one sentence, then one line
    (``INSTALL``) of what to do."""
    if importlib.util.find_spec("pixel3dmm") is None:
        return f"uv=pixel3dmm needs the Pixel3DMM package, which is not installed.\n{INSTALL}"
    ckpt = checkpoint_path(param)
    if not ckpt.is_file() and ckpt != cache_checkpoint():  # the runner fetches that one (Plugin.weights)
        return f"The Pixel3DMM checkpoint {ckpt} does not exist.\n{INSTALL}"
    return None


def _prepare_environment(ckpt: Path) -> None:
    base = ckpt.resolve().parent.parent
    if not os.environ.get("PIXEL3DMM_CODE_BASE") and (base / "assets").is_dir():
        os.environ["PIXEL3DMM_CODE_BASE"] = str(base)
    scratch = None
    for key in ("PIXEL3DMM_PREPROCESSED_DATA", "PIXEL3DMM_TRACKING_OUTPUT"):
        if not os.environ.get(key):
            scratch = scratch or tempfile.mkdtemp(prefix="vggtface-pixel3dmm-")
            os.environ[key] = scratch


def _safe_globals() -> list:
    """Classes a Lightning checkpoint's hyper-parameters (an OmegaConf config) pickle, for weights_only loading."""
    out: list = []
    try:
        import typing

        from omegaconf import DictConfig, ListConfig
        from omegaconf.base import ContainerMetadata, Metadata
        from omegaconf.nodes import AnyNode, BooleanNode, FloatNode, IntegerNode, StringNode

        out += [DictConfig, ListConfig, ContainerMetadata, Metadata, AnyNode, BooleanNode, FloatNode, IntegerNode,
                StringNode, typing.Any]
    except Exception:
        pass
    import collections

    out += [dict, list, collections.defaultdict, collections.OrderedDict]
    return out


def read_checkpoint(ckpt: Path, trust: bool) -> dict:
    """The checkpoint dict, read with ``torch.load(weights_only=True)`` unless ``trust``."""
    import torch

    if trust:
        return torch.load(str(ckpt), map_location="cpu", weights_only=False)
    try:
        with torch.serialization.safe_globals(_safe_globals()):
            return torch.load(str(ckpt), map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(
            f"The Pixel3DMM checkpoint {ckpt} cannot be read as plain weights ({first}); if it is the official uv.ckpt, "
            "allow full unpickling with --set uv.trust_checkpoint=true."
        ) from None


def load_network(ckpt: Path, device: str, trust: bool = False) -> Any:
    """The official ``system.net`` (eval mode, on ``device``) with the checkpoint's weights."""
    why = availability(str(ckpt))
    if why:
        raise UserError(why)
    _prepare_environment(ckpt)
    try:
        module = importlib.import_module("pixel3dmm.lightning.p3dmm_system")
    except ModuleNotFoundError as exc:
        raise UserError(
            f"Pixel3DMM is installed but its dependency '{exc.name}' is missing: install its requirements "
            f"(`pip install -r requirements.txt` in the pixel3dmm repository, see {REPO})."
        ) from None
    except Exception as exc:
        raise UserError(
            f"Importing Pixel3DMM failed ({type(exc).__name__}: {exc}); check its install and the PIXEL3DMM_CODE_BASE "
            f"environment variable (its README, 'Environment Paths')."
        ) from None
    state = read_checkpoint(ckpt, trust)
    try:
        cfg = state["hyper_parameters"]["cfg"]
        weights = state["state_dict"]
    except (KeyError, TypeError):
        raise UserError(f"The file {ckpt} is not a Pixel3DMM Lightning checkpoint (no hyper_parameters.cfg / state_dict).") from None
    try:
        system = module.system(cfg)
        result = system.load_state_dict(weights, strict=False)
    except Exception as exc:
        raise UserError(
            f"Building Pixel3DMM's network from {ckpt} failed ({type(exc).__name__}: {exc}); its DINO backbone comes "
            "from timm, which must be installed and, the first time, online (or have the weights in its cache)."
        ) from None
    total = len(system.state_dict())
    if total and len(result.missing_keys) >= total:
        raise UserError(f"None of the weights in {ckpt} match Pixel3DMM's network: give the official uv.ckpt.")
    return system.net.to(device).eval()
