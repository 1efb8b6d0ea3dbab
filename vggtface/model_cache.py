"""A per-process cache of loaded networks, so that a long-lived worker loads each model once.

Model plugins (VGGT, Pixel3DMM, the face parser) ask :func:`cached_model` for their network
with a key naming everything that makes two loads differ (weights identity and path, device,
dtype, architecture). The cache holds at most one network per ``kind``: asking for another key
of the same kind drops the old network first, so a process never holds two large models of
one kind. :func:`load_counts` tells how many times each kind was really loaded in this process
(the batch workers report it; tests count loads with it).
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import Any, Callable, Hashable, TypeVar

T = TypeVar("T")

_ENTRIES: dict[str, tuple[Hashable, Any]] = {}
_LOADS: Counter[str] = Counter()
_LOCK = threading.Lock()


def cached_model(kind: str, key: Hashable, load: Callable[[], T]) -> T:
    """The network of ``kind`` loaded for ``key``: the cached one when the key matches, else
    ``load()`` (after dropping the cached network of that kind), counted in :func:`load_counts`."""
    with _LOCK:
        entry = _ENTRIES.get(kind)
        if entry is not None and entry[0] == key:
            return entry[1]
        _ENTRIES.pop(kind, None)  # free the old network before building the new one
        entry = None
        model = load()
        _ENTRIES[kind] = (key, model)
        _LOADS[kind] += 1
        return model


def load_counts() -> dict[str, int]:
    """Kind -> number of real loads in this process so far."""
    with _LOCK:
        return dict(_LOADS)


def clear(kind: str | None = None) -> None:
    """Forget the cached network of ``kind`` (every kind when None); the counts stay."""
    with _LOCK:
        if kind is None:
            _ENTRIES.clear()
        else:
            _ENTRIES.pop(kind, None)
