"""The plugin contract: a light class with a name, a version, a typed params model and ``run``.

A plugin module must import quickly: torch, pycolmap and model code are imported inside
``run`` (or helpers it calls), never at module top level, so that ``vggtface --help`` and
``vggtface plugins`` stay fast.

A plugin never touches the store. ``run`` receives the upstream artifacts (read-only) and
its validated params and returns a :class:`Result`; the runner validates it against the
stage contract (``vggtface.stages``) and writes it atomically.

``UserError`` lives in :mod:`vggtface.errors`; it is re-exported here for plugins written
against ``from vggtface.plugin import UserError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict

from vggtface.errors import UserError

__all__ = ["ArtifactView", "Inputs", "Params", "Plugin", "Result", "UserError"]


class Params(BaseModel):
    """Base of every plugin's params model: unknown keys are rejected, values validated.

    Give every field a default and a one-line ``description`` (shown by ``vggtface plugins``).
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=True)


@runtime_checkable
class ArtifactView(Protocol):
    """What a plugin may read of one upstream artifact (read-only): its arrays by name (a name
    with ``/`` reads inside a sub-group, ``regions/mouth_interior``), their shapes without reading
    them, and the artifact's attrs (the plugin's attrs plus the runner's ``plugin``, ``params``,
    ``inputs`` ...). :class:`vggtface.artifacts.Artifact` is one; tests use a dict-backed double.
    """

    attrs: Mapping[str, Any]

    def __getitem__(self, name: str) -> np.ndarray: ...

    def __contains__(self, name: str) -> bool: ...

    def shape(self, name: str) -> tuple[int, ...]: ...

    def names(self) -> list[str]: ...


Inputs = Mapping[str, ArtifactView]
"""What ``Plugin.run`` receives: stage name -> artifact, one per input its stage's contract
declares (the runner guarantees each is present and passed that stage's contract)."""


@dataclass
class Result:
    """What a plugin returns.

    arrays: name -> array; a name with ``/`` is written inside a sub-group
        (``regions/mouth_interior``).
    attrs: JSON-serialisable values merged into the artifact's group attrs; a list of strings
        under ``warnings`` is also shown to the user (one line each) when the stage runs.
    files: relative file name -> bytes, written beside the arrays (``mesh.ply``).
    derived: names of arrays the plugin computed by the store's own recomputation rule from
        the very arrays it returns (``points = unproject_depths(depth, intrinsic, extrinsic)``):
        the store records their checksum without recomputing them to compare
        (:data:`vggtface.artifacts.DERIVED`). A wrong claim surfaces as a damaged artifact on read.
    """

    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    files: dict[str, bytes] = field(default_factory=dict)
    derived: tuple[str, ...] = ()


class Plugin:
    """Base class of all plugins. Subclasses set the class attributes and implement ``run``."""

    stage: ClassVar[str] = ""
    name: ClassVar[str] = ""
    version: ClassVar[str] = "1"
    Params: ClassVar[type[Params]] = Params
    summary: ClassVar[str] = ""
    licence: ClassVar[str | None] = None
    """Licence of the model weights or assets a plugin runs (shown by ``vggtface plugins``)."""
    location_params: ClassVar[tuple[str, ...]] = ()
    """Params that only say where external files are (a folder, a PLY, a cache directory).
    They are left out of the fingerprint: the files' contents enter it through
    :meth:`resources`, so moving the files or naming them another way reuses the cache."""

    def availability(self, params: Params) -> str | None:
        """Why this plugin cannot run here (missing package, weights) and the command that fixes
        it, or ``None`` when it can. Must be cheap: check with ``importlib.util.find_spec`` and
        file existence, never by importing heavy modules or loading weights."""
        return None

    def notice(self, params: Params) -> str | None:
        """What ``vggtface plugins`` shows instead of ``ok`` when the plugin can run but will
        first fetch something (``weights not cached; will download 5 GB from ...``), or None.
        Cheap, like :meth:`availability`."""
        return None

    def consistency(self, params: Params, others: Mapping[str, tuple["Plugin", Params]]) -> str | None:
        """Why this plugin's choice does not fit the other stages' choices of the same run
        (``others``: stage -> (plugin, params) of every stage the run needs), or ``None``.
        Checked before the first stage runs; must be cheap (read a small file at most)."""
        return None

    def resources(self, params: Params) -> dict[str, str]:
        """Identities of external resources (weights, template files, input files) that enter
        the fingerprint, e.g. ``{"weights": "sha256:..."}``. Default: none."""
        return {}

    def resources_in(self, params: Params, others: Mapping[str, tuple["Plugin", Params]]) -> dict[str, str]:
        """:meth:`resources` in a run whose stages chose ``others`` (stage -> (plugin, params)):
        for a plugin that reads files another stage's params name (the oracle reads the capture
        folder the frames stage reads). What the runner calls; default: :meth:`resources`."""
        return self.resources(params)

    def run(self, inputs: Inputs, params: Params) -> Result:
        """Compute this stage's arrays from the upstream artifacts (keyed by stage name).

        ``params`` is an instance of this plugin's ``Params``, already validated."""
        raise NotImplementedError
