"""Stage contracts: which upstream stages a stage reads and which arrays it must produce.

A contract names every required array with its dtype and a symbolic shape (``"V,h,w,3"``).
Symbols are bound across the arrays of one result and against the upstream artifacts
(``V`` from the frames, ``N`` from the template), so a plugin that returns 15 views where the
frames have 16, or a point map that is not ``[V,h,w,3]``, is rejected with a sentence that names
the array and the expected shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from vggtface.errors import UserError
from vggtface.plugin import Result


@dataclass(frozen=True)
class ArraySpec:
    dtype: str
    shape: str
    optional: bool = False
    help: str = ""

    @property
    def dims(self) -> list[str]:
        return [d.strip() for d in self.shape.split(",") if d.strip()]


@dataclass(frozen=True)
class StageContract:
    name: str
    inputs: tuple[str, ...]
    arrays: Mapping[str, ArraySpec]
    summary: str = ""
    bind: Callable[[Mapping[str, object]], dict[str, int]] | None = None
    """Symbols known from the upstream artifacts (e.g. ``{"V": 16}``)."""
    extra_checks: tuple[Callable[[Result], str | None], ...] = field(default_factory=tuple)

    def validate(self, result: Result, inputs: Mapping[str, object], plugin: str) -> None:
        """Raise :class:`UserError` naming the first array that breaks the contract."""
        known: dict[str, int] = dict(self.bind(inputs)) if self.bind else {}
        where = f"{self.name} plugin '{plugin}'"
        for name, spec in self.arrays.items():
            if name not in result.arrays:
                if spec.optional:
                    continue
                raise UserError(f"The {where} returned no array '{name}' (expected {spec.dtype} [{spec.shape}]).")
            arr = np.asarray(result.arrays[name])
            if arr.dtype != np.dtype(spec.dtype):
                raise UserError(
                    f"The {where} returned '{name}' as {arr.dtype}, expected {spec.dtype} [{spec.shape}]."
                )
            dims = spec.dims
            if arr.ndim != len(dims):
                raise UserError(
                    f"The {where} returned '{name}' with shape {list(arr.shape)}, expected [{spec.shape}]."
                )
            for sym, size in zip(dims, arr.shape):
                if sym.isdigit():
                    ok = int(sym) == size
                else:
                    ok = known.setdefault(sym, size) == size
                if not ok:
                    bound = {s: known.get(s, s) for s in dims}
                    expected = ",".join(str(bound[s]) if not s.isdigit() else s for s in dims)
                    raise UserError(
                        f"The {where} returned '{name}' with shape {list(arr.shape)}, expected [{expected}] "
                        f"([{spec.shape}])."
                    )
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise UserError(f"The {where} returned non-finite values in '{name}'.")
        for check in self.extra_checks:
            msg = check(result)
            if msg:
                raise UserError(f"The {where}: {msg}")
