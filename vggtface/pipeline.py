"""The pipeline runner: resolve each stage's plugin, fingerprint it, reuse or run, store.

fingerprint = sha256 over (stage, plugin name, plugin version, validated params, the
fingerprints of the input artifacts, the identities of external resources). A stage whose
fingerprint has a complete store is skipped; otherwise it runs under the workspace lock and
its store is written atomically. Changing a parameter therefore re-runs that stage and
everything downstream, nothing upstream, and switching back re-uses the earlier store.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from vggtface import __version__, downloads
from vggtface.artifacts import Artifact, ArtifactDamaged, Workspace, to_jsonable
from vggtface.config import Config, defaults, merge
from vggtface.errors import UserError
from vggtface.plugin import Params, Plugin
from vggtface.registry import ParamsError, load, make_params
from vggtface.stages import ORDER, STAGES, downstream_of, upstream_closure

CONFIG_FILE = "config.json"


@dataclass
class StageOutcome:
    stage: str
    plugin: str
    fingerprint: str
    status: str  # "ran" | "cached"
    seconds: float
    artifact: Artifact


@dataclass
class ResolvedStage:
    stage: str
    plugin: Plugin
    params: Params

    @property
    def params_json(self) -> dict[str, Any]:
        return self.params.model_dump(mode="json")


def fingerprint(stage: str, resolved: ResolvedStage, inputs: Mapping[str, str], resources: Mapping[str, str]) -> str:
    """Content address of a stage run (16 hex digits of a sha256).

    Params the plugin lists in ``location_params`` (where its external files are) are left
    out: those files enter by content through ``resources``, so moving a capture folder or
    naming the same template by another path keeps the fingerprint.
    """
    skip = set(getattr(resolved.plugin, "location_params", ()))
    doc = {
        "stage": stage,
        "plugin": resolved.plugin.name,
        "plugin_version": resolved.plugin.version,
        "params": {k: v for k, v in resolved.params_json.items() if k not in skip},
        "inputs": dict(sorted(inputs.items())),
        "resources": dict(sorted(resources.items())),
    }
    blob = json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def relocate(art: Artifact, resolved: ResolvedStage) -> None:
    """Point a cached artifact's attrs (in memory only) at the current location of its external
    files: the fingerprint ignores ``location_params``, so the store may come from a run where
    the capture folder (or template) had another path; every string attr starting with the
    old value is read as starting with the new one (``input``, ``sources`` ...)."""
    stored = art.attrs.get("params")
    if not isinstance(stored, dict):
        return
    current = resolved.params_json
    moves = [
        (stored[k], current[k])
        for k in getattr(resolved.plugin, "location_params", ())
        if isinstance(stored.get(k), str) and isinstance(current.get(k), str) and stored[k] and stored[k] != current[k]
    ]
    if not moves:
        return

    def move(value: Any) -> Any:
        if isinstance(value, str):
            for old, new in moves:
                if value == old or value.startswith(old.rstrip("/") + "/"):
                    return new + value[len(old):]
            return value
        if isinstance(value, list):
            return [move(v) for v in value]
        if isinstance(value, dict):
            return {k: move(v) for k, v in value.items()}
        return value

    art.attrs = {k: (v if k in ("fingerprint", "inputs", "resources") else move(v)) for k, v in art.attrs.items()}


EventHook = Callable[[str, StageOutcome | None, str], None]


def resolve_stage(config: Mapping[str, Mapping[str, Any]], stage: str) -> ResolvedStage:
    """``stage``'s plugin loaded and its params validated from ``config`` (stage -> {"plugin":
    name, **params}); a :class:`UserError` names the plugin or parameter at fault."""
    entry = dict(config.get(stage, {}))
    name = entry.pop("plugin")
    plugin = load(stage, name)
    if plugin.stage and plugin.stage != stage:
        raise UserError(f"The plugin '{name}' is a {plugin.stage} plugin, not a {stage} plugin.")
    return ResolvedStage(stage, plugin, make_params(stage, plugin, entry))


def validate_config(config: Mapping[str, Mapping[str, Any]]) -> dict[str, ResolvedStage]:
    """Every stage of ``config`` over the defaults, resolved and validated as a run does before
    its first stage (whatever ``--until``): for callers that plan several runs (a batch
    manifest's rows) and want every bad value refused before anything is computed."""
    merged = merge(defaults(), config)
    return {stage: resolve_stage(merged, stage) for stage in ORDER}


class Pipeline:
    """Runs stages of one workspace with one configuration.

    ``config`` maps stage -> {"plugin": name, **params}; missing stages take the defaults.
    ``on_event(stage, outcome, message)`` is called when a stage starts (outcome None) and
    ends.
    """

    def __init__(
        self,
        workspace: str | Workspace,
        config: Mapping[str, Mapping[str, Any]] | None = None,
        on_event: EventHook | None = None,
    ):
        self.workspace = workspace if isinstance(workspace, Workspace) else Workspace(workspace)
        self.config: Config = merge(defaults(), config or {})
        self.on_event = on_event
        self._saved: Config | None = None  # the workspace's config.json the configuration started from
        self._overrides: Config = dict(config or {})

    @classmethod
    def from_workspace(
        cls,
        workspace: str | Workspace,
        overrides: Mapping[str, Mapping[str, Any]] | None = None,
        on_event: EventHook | None = None,
    ) -> "Pipeline":
        """A pipeline with the configuration last used in ``workspace`` plus ``overrides``."""
        ws = workspace if isinstance(workspace, Workspace) else Workspace(workspace)
        saved = ws.read_json(CONFIG_FILE)
        saved = saved if isinstance(saved, dict) else {}
        pipe = cls(ws, merge(saved, overrides or {}), on_event)
        pipe._saved, pipe._overrides = saved, dict(overrides or {})
        return pipe

    # validation ----------------------------------------------------------------------------
    def validate(self) -> dict[str, ResolvedStage]:
        """Every stage of the configuration with its plugin loaded and its params validated,
        whichever stages a run will reach (``--until``): a bad value is refused before the
        first stage runs and never saved to config.json. A value the workspace's config.json
        holds (an earlier version's, a file edited by hand) is refused with a sentence naming
        that file and the command that resets it."""
        out: dict[str, ResolvedStage] = {}
        for stage in ORDER:
            try:
                out[stage] = self.resolve(stage)
            except UserError as exc:
                raise self._blame_saved(stage, exc) from None
        return out

    def _blame_saved(self, stage: str, exc: UserError) -> UserError:
        """``exc`` reworded when the saved config.json, not this run's options, holds the bad value."""
        if not self._saved or stage not in self._saved:
            return exc
        try:
            Pipeline(self.workspace, self._overrides).resolve(stage)
        except UserError:
            return exc  # the options of this run are at fault too
        ws = self.workspace
        where = ws.display(f"{ws.root}/{CONFIG_FILE}")
        given = self.config.get("frames", {}).get("input")
        source = given if isinstance(given, str) and given else "INPUT"
        param = getattr(exc, "param", None) if isinstance(exc, ParamsError) else None
        fix = f"--set {param}=VALUE" if param else f"--set {stage}=PLUGIN"
        return UserError(
            f"{str(exc).rstrip('.')}; that value is saved in {where} (the configuration the next run starts from): "
            f"reset it with `vggtface run {source} -w {ws.url} {fix}`, or start from the defaults with "
            f"`vggtface run {source} -w {ws.url} --fresh`."
        )

    # resolution ----------------------------------------------------------------------------
    def resolve(self, stage: str) -> ResolvedStage:
        return resolve_stage(self.config, stage)

    def _others(self, resolved: Mapping[str, ResolvedStage]) -> dict[str, tuple[Plugin, Any]]:
        """stage -> (plugin, params) of every stage of this configuration, for ``resources_in``
        (the same whichever stages a command runs): ``resolved``, and the others resolved here
        (a stage whose plugin does not load is left out)."""
        out = {}
        for stage in ORDER:
            try:
                rs = resolved[stage] if stage in resolved else self.resolve(stage)
            except UserError:
                continue
            out[stage] = (rs.plugin, rs.params)
        return out

    # running -------------------------------------------------------------------------------
    def run(
        self, stages: list[str] | None = None, force: set[str] | frozenset[str] = frozenset()
    ) -> list[StageOutcome]:
        """Run ``stages`` (default: all, in order) and whatever they need that is not current.

        Upstream stages not listed are taken from the workspace's current artifacts when they
        exist and match this configuration; otherwise they run too. A stage in ``force`` runs
        even if cached, and so does every needed stage downstream of it (nothing upstream).
        """
        wanted = stages or ORDER
        needed = [s for s in ORDER if any(s in upstream_closure(w) for w in wanted)]
        force = {s for s in needed if any(f in upstream_closure(s) for f in force)}
        every = self.validate()
        resolved = {s: every[s] for s in needed}
        fetch = self.preflight(needed, resolved, force)
        self._download(fetch)
        cached = None if force else self._all_cached(needed, resolved)
        if cached is not None:  # nothing to run and nothing to record: read only (no lock, no writes)
            for outcome in cached:
                self._emit(outcome.stage, outcome, "cached")
                self._emit_warnings(outcome.stage, outcome.artifact)
            return cached
        outcomes: dict[str, StageOutcome] = {}
        with self.workspace.lock():
            self.workspace.clean_temporaries()
            for _ in range(len(needed) + 1):
                try:
                    for stage in needed:
                        if stage not in outcomes:
                            outcomes[stage] = self._run_one(resolved[stage], outcomes, force=stage in force)
                    break
                except ArtifactDamaged as exc:  # a downstream plugin read a damaged upstream array
                    self._discard(exc)
                    dropped = [exc.stage, *downstream_of(exc.stage)]
                    outcomes = {k: v for k, v in outcomes.items() if k not in dropped}
            self.workspace.write_json(CONFIG_FILE, self.config)  # only once every stage succeeded
        return [outcomes[s] for s in needed]

    def preflight(
        self, needed: list[str], resolved: Mapping[str, ResolvedStage], force: set[str] | frozenset[str] = frozenset()
    ) -> list[tuple[str, "downloads.WeightFile"]]:
        """Before the first stage runs: every needed stage that is not stored (or is forced) must
        have its model files (``Plugin.weights``: present with a good checksum, or downloadable
        now) and be able to run here (``availability``), and every plugin's choice must fit the
        others' (``consistency``). All problems are reported at once, one sentence each (and at
        most one line of what to do), in one :class:`UserError`. Returns the (stage, file) pairs
        to download before the first stage."""
        ws = self.workspace
        others = {s: (rs.plugin, rs.params) for s, rs in resolved.items()}
        fps: dict[str, str] = {}
        problems: list[str] = []
        fetch: list[tuple[str, downloads.WeightFile]] = []
        for stage in needed:
            rs = resolved[stage]
            why = rs.plugin.consistency(rs.params, others)
            if why and why not in problems:
                problems.append(why)
            stored = False
            if stage not in force and all(i in fps for i in STAGES[stage].inputs):
                try:
                    resources = dict(rs.plugin.resources_in(rs.params, others))
                    fp = fingerprint(stage, rs, {i: fps[i] for i in STAGES[stage].inputs}, resources)
                except UserError as exc:  # e.g. a weights file that does not exist
                    problems.append(f"Stage '{stage}' cannot run with plugin '{rs.plugin.name}': {exc}")
                    continue
                fps[stage] = fp
                try:
                    stored = ws.is_complete(stage, fp)
                except UserError:
                    stored = False
            if not stored:
                planned = downloads.plan(rs.plugin.weights(rs.params))  # availability() leaves these to the runner
                problems += [self._cannot(rs, sentence) for sentence in planned.problems]
                fetch += [(stage, wf) for wf in planned.fetch]
                reason = rs.plugin.availability(rs.params)
                if reason:
                    problems.append(self._cannot(rs, reason))
        if len(problems) == 1:
            raise UserError(problems[0])
        if problems:
            raise UserError(
                f"{len(problems)} problems, found before any stage ran:\n"
                + "\n".join(
                    ("  " if i == 0 else "    ") + line for p in problems for i, line in enumerate(p.splitlines())
                )
            )
        return fetch

    @staticmethod
    def _cannot(rs: ResolvedStage, reason: str) -> str:
        return f"Stage '{rs.stage}' cannot run with plugin '{rs.plugin.name}': {reason[:1].lower()}{reason[1:]}"

    def _download(self, fetch: list[tuple[str, "downloads.WeightFile"]]) -> None:
        """Download the files :meth:`preflight` found missing, saying first what and how big
        (``info:`` events, which the CLI prints)."""
        if not fetch:
            return
        stage = fetch[0][0]
        downloads.fetch_all([wf for _, wf in fetch], echo=lambda line: self._emit(stage, None, f"info: {line}"))

    def _weights_for(self, rs: ResolvedStage) -> bool:
        """The model files of one stage about to run, downloaded when missing (a UserError when
        they cannot be); whether anything was downloaded."""
        planned = downloads.plan(rs.plugin.weights(rs.params))
        if len(planned.problems) == 1:
            raise UserError(self._cannot(rs, planned.problems[0]))
        if planned.problems:
            raise UserError(
                f"{len(planned.problems)} problems with the model files of stage '{rs.stage}':\n"
                + "\n".join("  " + self._cannot(rs, p) for p in planned.problems)
            )
        self._download([(rs.stage, wf) for wf in planned.fetch])
        return bool(planned.fetch)

    def _all_cached(self, needed: list[str], resolved: Mapping[str, ResolvedStage]) -> list[StageOutcome] | None:
        """The outcomes when every needed stage is stored, current and intact and the saved
        configuration is this one; else None (then the run takes the lock)."""
        ws = self.workspace
        fps: dict[str, str] = {}
        out = []
        others = self._others(resolved)
        for stage in needed:
            rs = resolved[stage]
            resources = dict(rs.plugin.resources_in(rs.params, others))
            fp = fingerprint(stage, rs, {n: fps[n] for n in STAGES[stage].inputs}, resources)
            fps[stage] = fp
            try:
                rec = ws.current_record(stage)
            except UserError:
                return None
            if rec is None or rec.get("fingerprint") != fp or not ws.is_complete(stage, fp):
                return None
            art = ws.open(stage, fp)
            if art.quick_check() is not None:
                return None
            relocate(art, rs)
            out.append(StageOutcome(stage, rs.plugin.name, fp, "cached", float(art.attrs.get("seconds", 0.0)), art))
        if to_jsonable(ws.read_json(CONFIG_FILE)) != to_jsonable(self.config):
            return None
        return out

    def _discard(self, exc: ArtifactDamaged) -> None:
        """Warn about a damaged store and remove it, so that its stage runs again."""
        ws = self.workspace
        self._emit(
            exc.stage, None, f"warning: {exc.stage} store {exc.fingerprint} is damaged ({exc.what}); recomputing it"
        )
        path = ws.store_path(exc.stage, exc.fingerprint)
        if ws.fs.exists(path):
            ws.fs.rm(path, recursive=True)

    def run_stage(self, stage: str, force: bool = False) -> StageOutcome:
        """Run one stage on the workspace's current upstream artifacts (``stage run``).

        Upstream stages are taken as they are current, except a stale one (built from inputs
        that are no longer current, see :func:`stale_reasons`) or a damaged one: those are
        rebuilt first with this configuration, so the stage never mixes results of two
        configurations.
        """
        every = self.validate()
        resolved = every[stage]
        chain = upstream_closure(stage)[:-1]
        chosen = {s: every[s] for s in [*chain, stage]}
        if "template" not in chosen:  # e.g. an oracle geometry: its capture must fit the template in use
            chosen["template"] = every["template"]
        others = {s: (r.plugin, r.params) for s, r in chosen.items()}
        for name in [*chain, stage]:
            why = chosen[name].plugin.consistency(chosen[name].params, others)
            if why:
                raise UserError(why)

        def missing(name: str) -> UserError:
            return UserError(
                f"Stage '{stage}' needs the '{name}' artifact, which workspace {self.workspace.url} does not have; "
                f"run `vggtface stage run {name} -w {self.workspace.url}` or `vggtface run INPUT -w "
                f"{self.workspace.url}` first."
            )

        present = {name: self.workspace.current(name) for name in [*chain, stage]}
        deleted = self._missing_to_rebuild(stage, chain, present)
        for name in STAGES[stage].inputs:
            if present[name] is None and name not in deleted:
                raise missing(name)
        with self.workspace.lock():
            self.workspace.clean_temporaries()
            for _ in range(len(chain) + 2):
                try:
                    upstream: dict[str, StageOutcome] = {}
                    current = {name: self.workspace.current(name) for name in [*chain, stage]}
                    rebuild = self._missing_to_rebuild(stage, chain, current)
                    for name in chain:
                        art = current[name]
                        if art is None and name in rebuild:  # deleted, but a stage below was built from it
                            for i in STAGES[name].inputs:
                                if i not in upstream:
                                    raise missing(i)
                            upstream[name] = self._run_one(self.resolve(name), upstream, force=False)
                            continue
                        if art is None:  # not needed unless a stale stage below must be rebuilt
                            continue
                        recorded = art.attrs.get("inputs")
                        changed = art.quick_check() is not None or (
                            isinstance(recorded, dict)
                            and any(
                                i in upstream and recorded.get(i) != upstream[i].fingerprint
                                for i in STAGES[name].inputs
                            )
                        )
                        if changed:  # stale or damaged: rebuild it on the current upstream
                            for i in STAGES[name].inputs:
                                if i not in upstream:
                                    raise missing(i)
                            upstream[name] = self._run_one(self.resolve(name), upstream, force=False)
                        else:
                            upstream[name] = StageOutcome(
                                name, art.attrs.get("plugin", "?"), art.fingerprint, "current", 0.0, art
                            )
                    outcome = self._run_one(resolved, upstream, force=force)
                    break
                except ArtifactDamaged as exc:
                    self._discard(exc)
            else:  # pragma: no cover - a store damaged again at every attempt
                raise UserError(
                    f"The stores of workspace {self.workspace.url} keep failing their checksums; check the disk."
                )
            saved = self.workspace.read_json(CONFIG_FILE) or {}
            for name in [*chain, stage]:
                if upstream.get(name) is None or upstream[name].status != "current":
                    saved[name] = self.config[name]
            self.workspace.write_json(CONFIG_FILE, saved)
            return outcome

    @staticmethod
    def _missing_to_rebuild(stage: str, chain: list[str], current: Mapping[str, Artifact | None]) -> set[str]:
        """The upstream stages of ``stage run STAGE`` that have no current store but must be
        rebuilt: a current stage at or below it in the chain (STAGE's own current store too)
        records it as an input, i.e. its store was deleted (``stage list`` then calls the
        stages below stale), or another stage to rebuild needs it. ``current``: stage -> its
        current artifact (None when it has none), for the chain and STAGE."""
        rebuild: set[str] = set()
        for name in reversed(chain):
            if current.get(name) is not None:
                continue
            for s in [*chain, stage]:
                if name not in STAGES[s].inputs:
                    continue
                art = current.get(s)
                recorded = art.attrs.get("inputs") if art is not None else None
                if s in rebuild or (isinstance(recorded, dict) and name in recorded):
                    rebuild.add(name)
        return rebuild

    def _run_one(self, rs: ResolvedStage, upstream: Mapping[str, StageOutcome], force: bool) -> StageOutcome:
        stage = rs.stage
        contract = STAGES[stage]
        inputs = {name: upstream[name].artifact for name in contract.inputs}
        input_fps = {name: art.fingerprint for name, art in inputs.items()}
        ws = self.workspace
        for attempt in range(2):
            resources = dict(rs.plugin.resources_in(rs.params, self._others({stage: rs})))  # a download changes them
            fp = fingerprint(stage, rs, input_fps, resources)
            if not force and ws.is_complete(stage, fp):
                art = ws.open(stage, fp)
                damage = art.quick_check()
                if damage is not None:
                    self._discard(ArtifactDamaged(stage, fp, ws.display(art.path), damage))
            if not force and ws.is_complete(stage, fp):
                ws.set_current(stage, fp, rs.plugin.name)
                relocate(art, rs)
                outcome = StageOutcome(stage, rs.plugin.name, fp, "cached", float(art.attrs.get("seconds", 0.0)), art)
                self._emit(stage, outcome, "cached")
                self._emit_warnings(stage, art)
                return outcome
            if attempt or not self._weights_for(rs):
                break
        reason = rs.plugin.availability(rs.params)
        if reason:
            raise UserError(f"Stage '{stage}' cannot run with plugin '{rs.plugin.name}': {reason}")
        self._emit(stage, None, "running")
        attrs = {
            "stage": stage,
            "plugin": rs.plugin.name,
            "plugin_version": rs.plugin.version,
            "params": rs.params_json,
            "inputs": input_fps,
            "resources": resources,
            "fingerprint": fp,
            "vggtface_version": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        with ws.begin(stage, fp, attrs) as pending:
            start = time.perf_counter()
            result = rs.plugin.run(inputs, rs.params)
            seconds = time.perf_counter() - start
            contract.validate(result, inputs, rs.plugin.name)
            pending.write(result, {**attrs, "seconds": round(seconds, 4)})
            pending.commit()
        ws.set_current(stage, fp, rs.plugin.name)
        outcome = StageOutcome(stage, rs.plugin.name, fp, "ran", seconds, ws.open(stage, fp))
        self._emit(stage, outcome, "ran")
        self._emit_warnings(stage, outcome.artifact)
        return outcome

    def _emit_warnings(self, stage: str, art) -> None:
        """Re-tell the warnings a plugin recorded in its artifact (``attrs['warnings']``, a list
        of sentences) each time the stage runs or is read from the cache."""
        for text in art.attrs.get("warnings", None) or []:
            self._emit(stage, None, f"warning: {stage}: {text}")

    def _emit(self, stage: str, outcome: StageOutcome | None, message: str) -> None:
        if self.on_event is not None:
            self.on_event(stage, outcome, message)


def stale_reasons(workspace: Workspace) -> dict[str, str]:
    """Stage -> why its current artifact is stale: it was built from an input artifact that is
    no longer that input's current one ("tracks changed"), or from a stale one ("fusion is
    stale"), or an input has no current artifact. Stores without recorded inputs (made by
    hand) are never stale."""
    current = {s: workspace.current(s) for s in ORDER}
    out: dict[str, str] = {}
    for stage in ORDER:
        art = current[stage]
        recorded = art.attrs.get("inputs") if art is not None else None
        if not isinstance(recorded, dict):
            continue
        why = []
        for name in STAGES[stage].inputs:
            have = current.get(name)
            if have is None:
                why.append(f"{name} missing")
            elif recorded.get(name) != have.fingerprint:
                why.append(f"{name} changed")
            elif name in out:
                why.append(f"{name} is stale")
        if why:
            out[stage] = ", ".join(why)
    return out


def stage_table(workspace: Workspace) -> list[dict[str, Any]]:
    """One row per stage: status ("complete", "stale", "not run"), why stale, plugin,
    fingerprint, seconds, number of stored runs."""
    stale = stale_reasons(workspace)
    rows = []
    for stage in ORDER:
        art = workspace.current(stage)
        runs = workspace.runs(stage)
        if art is None:
            rows.append(
                {
                    "stage": stage,
                    "status": "not run",
                    "stale": "",
                    "plugin": "",
                    "fingerprint": "",
                    "seconds": None,
                    "runs": len(runs),
                }
            )
        else:
            rows.append(
                {
                    "stage": stage,
                    "status": "stale" if stage in stale else "complete",
                    "stale": stale.get(stage, ""),
                    "plugin": art.attrs.get("plugin", ""),
                    "fingerprint": art.fingerprint,
                    "seconds": art.attrs.get("seconds"),
                    "runs": len(runs),
                }
            )
    return to_jsonable(rows)
