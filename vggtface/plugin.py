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
from pathlib import Path
from typing import Any, ClassVar, Mapping, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator
from pydantic_core import PydanticCustomError

from vggtface.errors import UserError

__all__ = ["ArtifactView", "Inputs", "Params", "Plugin", "Result", "UserError", "WeightFile"]


def _scalar_kind(annotation: Any) -> str | None:
    """``"bool"`` for a bool field, ``"number"`` for an int or float field (``Optional`` and
    ``Annotated`` included), else None: the kinds whose values :class:`Params` checks strictly."""
    import typing

    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _scalar_kind(typing.get_args(annotation)[0])
    if origin is typing.Union or type(annotation).__name__ == "UnionType":
        kinds = {_scalar_kind(a) for a in typing.get_args(annotation) if a is not type(None)}
        return kinds.pop() if len(kinds) == 1 else None
    if annotation is bool:
        return "bool"
    if annotation in (int, float):
        return "number"
    return None


class Params(BaseModel):
    """Base of every plugin's params model: unknown keys are rejected, values validated.

    Give every field a default and a one-line ``description`` (shown by ``vggtface plugins``).
    Float fields refuse inf and NaN (a field that means "no limit" by ``inf`` says so with
    ``Field(allow_inf_nan=True)``); a bool field takes only true/false (not 1, not "yes") and
    an int or float field never takes true/false, whether the value comes from TOML or ``--set``.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _strict_bools_and_numbers(cls, values: Any) -> Any:
        if not isinstance(values, Mapping):
            return values
        for name, value in values.items():
            spec = cls.model_fields.get(name)
            if spec is None or value is None:
                continue
            kind = _scalar_kind(spec.annotation)
            if kind == "bool" and not isinstance(value, (bool, np.bool_)):
                raise PydanticCustomError("vggtface_bool", "give true or false", {"field": name, "value": value})
            if kind == "number" and isinstance(value, (bool, np.bool_)):
                raise PydanticCustomError("vggtface_number", "give a number, not true or false",
                                          {"field": name, "value": value})
        return values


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


@dataclass(frozen=True)
class WeightFile:
    """A model file a plugin needs, where it comes from and where it lives (``vggtface models``).

    Exactly one source: ``url`` (HTTP(S)), ``gdrive_id`` (a Google Drive file id, fetched with
    gdown) or ``hub_repo`` + ``hub_revision`` + ``hub_filename`` (the Hugging Face hub, kept in
    huggingface_hub's own cache, so ``path`` stays None). ``size`` is approximate, in bytes.
    ``sha256``: a pinned checksum where one is known; otherwise the checksum is recorded at the
    first complete download and checked against afterwards (trust on first use).
    """

    name: str
    """Unique id, lower case with dashes (``pixel3dmm-uv``); ``VGGTFACE_MODELS_URL_<NAME>`` overrides its URL."""
    group: str
    """What ``vggtface models download GROUP`` calls it (``vggt``, ``pixel3dmm``, ``facer``)."""
    purpose: str
    """What it is for, a few words (``Pixel3DMM UV network``)."""
    licence: str
    path: Path | None = None
    """Where the file lives (absolute); None for a hub file."""
    url: str = ""
    gdrive_id: str = ""
    hub_repo: str = ""
    hub_revision: str = ""
    hub_filename: str = ""
    size: int | None = None
    sha256: str = ""
    optional: bool = False
    """The plugin still runs without it, with a warning (e.g. a mask made another way): offline,
    a missing optional file is not an error."""
    local_param: str = ""
    """The parameter that names a local copy instead (``geometry.weights``), for the messages."""
    unused: str = ""
    """Why the plugin, as installed, would not read it (``pyfacer is not installed``): listed and
    downloadable with ``vggtface models``, never fetched by a run."""

    def __post_init__(self) -> None:
        sources = [bool(self.url), bool(self.gdrive_id), bool(self.hub_repo and self.hub_filename)]
        if sum(sources) != 1:
            raise ValueError(f"weight file {self.name}: give exactly one of url, gdrive_id or hub_repo+hub_filename")
        if self.path is None and not self.hub_repo:
            raise ValueError(f"weight file {self.name}: a url or gdrive_id file needs its path")

    @property
    def source(self) -> str:
        """``url``, ``gdrive`` or ``hub``."""
        return "url" if self.url else "gdrive" if self.gdrive_id else "hub"

    @property
    def filename(self) -> str:
        return self.hub_filename if self.hub_repo else Path(str(self.path)).name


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

    def weights(self, params: Params) -> list[WeightFile]:
        """The downloadable model files this plugin needs with ``params`` (none by default): the
        runner fetches the missing ones before the first stage runs (unless offline) and
        ``vggtface models`` lists them. A file the user named by a parameter is not declared.
        Cheap, like :meth:`availability`; when a declared file is missing, :meth:`availability`
        leaves it to the runner."""
        return []

    def resources(self, params: Params) -> dict[str, str]:
        """Identities of external resources (weights, template files, input files) that enter
        the fingerprint, e.g. ``{"weights": "sha256:..."}``. Default: none."""
        return {}

    def resources_in(self, params: Params, others: Mapping[str, tuple["Plugin", Params]]) -> dict[str, str]:
        """:meth:`resources` in a run whose stages chose ``others`` (stage -> (plugin, params)):
        for a plugin that reads files another stage's params name (the oracle reads the capture
        folder the frames stage reads). What the runner calls; default: :meth:`resources`."""
        return self.resources(params)

    def suggested_config(
        self, params: Params, others: Mapping[str, tuple["Plugin", Params]]
    ) -> dict[str, dict[str, Any]]:
        """Configuration entries (stage -> ``{"plugin": ..., param: value}``) this plugin suggests
        for the run whose stages chose ``others`` (stage -> (plugin, params), as planned): the
        runner applies an entry only to a stage that neither the given configuration nor the
        workspace's saved one chooses, the earliest stage's suggestion first
        (:func:`vggtface.suggestions.with_suggestions`). The oracle plugins suggest the template
        a synthetic capture was made with. Cheap, like :meth:`consistency`; default: none."""
        return {}

    def changed_params(self, params: Params) -> dict[str, Any]:
        """The params (JSON values) other than :attr:`location_params` that differ from the
        defaults: what ``--set`` must give to choose this configuration again."""
        given = params.model_dump(mode="json")
        try:
            default = self.Params().model_dump(mode="json")
        except ValueError:  # a params model without defaults for every field: all of them count
            default = {}
        return {k: v for k, v in given.items() if k not in self.location_params and default.get(k, object()) != v}

    def identity(self, params: Params) -> dict[str, Any]:
        """What this plugin's output depends on besides its inputs, as JSON: its name, version,
        :meth:`changed_params` and :meth:`resources` (the files' checksums). A record that can be
        compared later without the runner: a synthetic capture keeps its template's, and the
        oracle plugins compare it with the template of the run."""
        return {
            "plugin": self.name,
            "version": self.version,
            "settings": self.changed_params(params),
            "resources": dict(sorted(self.resources(params).items())),
        }

    def run(self, inputs: Inputs, params: Params) -> Result:
        """Compute this stage's arrays from the upstream artifacts (keyed by stage name).

        ``params`` is an instance of this plugin's ``Params``, already validated."""
        raise NotImplementedError
