"""Which torch device a plugin runs on: one answer for every plugin (``device`` params)."""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator

from vggtface.errors import UserError

_DEVICE = re.compile(r"^(auto|cpu|mps|cuda(:\d+)?)$")


def valid_device_name(value: str) -> str:
    """The device syntax every ``device`` param accepts (checked without torch): ``auto``,
    ``cpu``, ``cuda``, ``cuda:N``, ``mps``."""
    if not _DEVICE.match(value):
        raise ValueError("must be auto, cpu, cuda, cuda:N or mps")
    return value


DeviceName = Annotated[str, AfterValidator(valid_device_name)]
"""Type of a plugin's ``device`` param: one syntax everywhere (``geometry.device=cuda:1``)."""


def pick_device(device: str, param: str = "device") -> str:
    """``auto`` -> ``cuda``, else ``mps``, else ``cpu``. An explicit ``cpu``, ``cuda``, ``cuda:N``
    or ``mps`` is returned as given once torch confirms it is there; an unknown name or a device
    torch does not see raises a :class:`UserError` naming the parameter ``param``.
    """
    import torch

    mps = getattr(torch.backends, "mps", None)
    has_mps = bool(mps is not None and mps.is_available())
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "mps" if has_mps else "cpu"
    kind, colon, index = device.partition(":")
    if kind == "cuda" and (not colon or index.isdigit()):
        if not torch.cuda.is_available():
            raise UserError(
                f"Parameter '{param}' is {device} but torch sees no CUDA GPU: use {param}=auto or {param}=cpu."
            )
        count = torch.cuda.device_count()
        if colon and int(index) >= count:
            raise UserError(
                f"Parameter '{param}' is {device} but torch sees {count} CUDA GPU(s): use {param}=cuda:0 to "
                f"cuda:{count - 1}."
            )
        return device
    if device == "mps" and not has_mps:
        raise UserError(
            f"Parameter '{param}' is mps but the MPS backend is not available: use {param}=auto or {param}=cpu."
        )
    if device not in ("cpu", "mps"):
        raise UserError(f"Parameter '{param}' must be auto, cpu, cuda, cuda:N or mps, not '{device}'.")
    return device
