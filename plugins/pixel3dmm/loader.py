"""Find Pixel3DMM's UV weights and build our network from them.

Checkpoint: the ``checkpoint`` parameter, else ``$PIXEL3DMM_UV_CKPT``, else
``$PIXEL3DMM_CODE_BASE/pretrained_weights/uv.ckpt`` (where the official installer puts it),
else the user cache's ``models/pixel3dmm/uv.ckpt`` (``vggtface models download pixel3dmm``).
Either the official Lightning ``uv.ckpt`` or a ``.safetensors`` file from ``vggtface models convert``.

Loading (:func:`build_network`): the network is built from the stored config, sized from the
weights (:mod:`.spec`), on the meta device, then the checkpoint's tensors are assigned to it.
Every tensor of the network must be in the file with its shape, and every tensor of the file
must be the network's or one of the names the UV path never reads (:data:`.spec.NOT_ON_UV_PATH`,
listed in :attr:`LoadedNetwork.skipped`); anything else is a :class:`UserError` naming it.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from vggtface.errors import UserError
from vggtface.user_cache import user_cache_dir

from .checkpoint import read_weights
from .spec import NOT_NETWORK, NOT_ON_UV_PATH, PREFIX, UVNetSpec, spec_from_weights

INSTALL = (
    "To fix: `vggtface models download pixel3dmm` (or set uv.checkpoint=/path/to/uv.ckpt or a converted "
    ".safetensors), or use uv=folder with UV maps made elsewhere."
)
"""The one line of what to do that follows each availability sentence."""
TIMM_INSTALL = "To fix: `pip install 'vggtface[models]'` (or `pip install timm`), or use uv=folder."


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
    """Why the network cannot be loaded here, or None: one sentence, then one line of what to do."""
    if importlib.util.find_spec("timm") is None:
        return f"uv=pixel3dmm needs the timm package (its DINO backbone), which is not installed.\n{TIMM_INSTALL}"
    ckpt = checkpoint_path(param)
    if not ckpt.is_file() and ckpt != cache_checkpoint():  # the runner fetches that one (Plugin.weights)
        return f"The Pixel3DMM checkpoint {ckpt} does not exist.\n{INSTALL}"
    return None


def is_skipped(name: str) -> bool:
    """Whether a checkpoint name is one the UV path never reads."""
    return name in NOT_NETWORK or (name.startswith(PREFIX) and name[len(PREFIX):].startswith(NOT_ON_UV_PATH))


def build_empty(spec: UVNetSpec):
    """The network for ``spec`` on the meta device (no memory; for names and shapes, or to assign weights)."""
    import torch

    from .network import Pixel3DMMUVNet

    with torch.device("meta"):
        return Pixel3DMMUVNet(spec)


@dataclass
class LoadedNetwork:
    """A built network and what its loading read and skipped."""

    net: Any
    spec: UVNetSpec
    config: dict
    skipped: list[str] = field(default_factory=list)


def _listing(names: list[str], limit: int = 4) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def build_network(cfg: Mapping, weights: Mapping[str, Any], source: str = "the checkpoint") -> LoadedNetwork:
    """Our network with the checkpoint's tensors (``net.``-prefixed names), float32, eval mode, CPU."""
    import torch

    spec = spec_from_weights(cfg, {k: tuple(v.shape) for k, v in weights.items()})
    net = build_empty(spec)
    wanted = {PREFIX + k: tuple(v.shape) for k, v in net.state_dict().items()}
    missing = [k for k in wanted if k not in weights]
    if missing:
        raise UserError(f"{source} lacks the tensor(s) {_listing(missing)} that the Pixel3DMM UV network needs.")
    unexpected = sorted(k for k in weights if k not in wanted and not is_skipped(k))
    if unexpected:
        raise UserError(f"{source} has tensor(s) {_listing(unexpected)} that the Pixel3DMM UV path does not know; "
                        "is it the UV checkpoint (uv.ckpt)?")
    for key, shape in wanted.items():
        if tuple(weights[key].shape) != shape:
            raise UserError(f"{source} has {key} of shape {list(weights[key].shape)}, expected {list(shape)}.")
    state = {k[len(PREFIX):]: weights[k].to(torch.float32) for k in wanted}
    net.load_state_dict(state, strict=True, assign=True)
    skipped = sorted(k for k in weights if k not in wanted)
    return LoadedNetwork(net=net.eval().requires_grad_(False), spec=spec, config=dict(cfg), skipped=skipped)


def load_network(ckpt: str | os.PathLike, device: str = "cpu", trust: bool = False, config: Mapping | None = None):
    """Read ``ckpt`` safely (:func:`.checkpoint.read_weights`) and build the network on ``device``."""
    why = availability(str(ckpt))
    if why:
        raise UserError(why)
    cfg, weights = read_weights(ckpt, trust=trust, config=config)
    loaded = build_network(cfg, weights, source=f"The Pixel3DMM checkpoint {ckpt}")
    if loaded.skipped:
        import logging

        logging.getLogger("vggtface.uv").info("Pixel3DMM: %d tensor(s) not on the UV path skipped: %s",
                                              len(loaded.skipped), _listing(loaded.skipped, 20))
    loaded.net = loaded.net.to(device)
    return loaded


