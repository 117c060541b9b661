"""Where a sweep's tube comes from: a `TubeSource`, chosen by name in the sweep file's `[tube] source`.

    [tube]
    source = "gotube"                                              # the default: the noisy expert's GoTube tube
    source = { name = "recorded", recordings = "demos.npz" }       # a tube from recorded trajectories
    source = { name = "mymodule:make_source", scale = 2.0 }        # a user's construction, 'module:factory'

A source is a small object (`TubeSource`):

* `record(request)`: what determines its tube (JSON). A stored tube is
  used only if it was built from the same record (its `settings_hash`), so
  a changed source or file is never taken for an old one;
* `identity()`: what it adds to the ids of the cells that use its tube,
  beyond the env, the expert, the space and the horizon;
* `build(request) -> BuiltTube`: the tube, its metadata and the arrays kept
  beside it. The metadata must count what the tube cost the expert
  (`expert_calls`) and say whether its bound reached its target
  (`converged`); the tube's own `coordinates` must be the requested space's.

A `TubeRequest` is what the sweep asks for: the resolved expert, the space
("obs", "obs+action", "state": the sweep's tube variant), the horizon, the
loop's σ and a seed. Storage (`experiments.tube_store.ensure_tube`: verify
or build, refuse an unconverged tube, save with figures), diagnosis and
figures are the same for every source.

Built in:

* "gotube": the GoTube-style construction from counted noisy-expert
  rollouts (`experiments.expert_tube.build_tube`), with the `[tube]` table's
  GoTube fields; one expert call per rollout step.
* "recorded": a tube from recorded trajectories (`tube.recorded`: a
  recordings .npz or "minari:ID") with `RecordedTubeConfig`'s options
  (gamma, quantile, ...); its expert calls are the recorded live steps,
  paid when they were recorded. The recordings must be of the sweep's env.

A new construction is one class or factory plus `register_tube_source`
(tests/experiments/test_tube_sources.py defines one in the test file and runs
a sweep with it), or a 'module:factory' name, imported when the sweep file
is read.
"""

from __future__ import annotations

import abc
import dataclasses
import hashlib
import importlib
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tubedagger.experiments.expert_tube import ResolvedExpert

DEFAULT_SOURCE = "gotube"


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeRequest:
    """What a sweep asks of a tube source."""

    resolved: ResolvedExpert
    """The sweep's expert, loaded and hashed once (its env is the tube's env)."""
    space: str
    """"obs", "obs+action" or "state": the coordinates the tube gate compares (the sweep's tube variant)."""
    horizon: int
    """Tube slices: the loop's episode length unless `[tube] horizon` says otherwise."""
    sigma: float
    """The loop's σ (the noise of the expert's executed actions in its supervisor mode)."""
    seed: int = 0
    progress_fn: Callable[[int, dict], None] | None = None
    """progress_fn(samples, info) while a tube is built from samples (GoTube's batches)."""

    @property
    def env_name(self) -> str:
        return self.resolved.env_name


@dataclasses.dataclass(frozen=True, kw_only=True)
class BuiltTube:
    """A source's tube with what is stored beside it."""

    tube: Any
    """The `tube.Tube`."""
    metadata: dict
    """JSON metadata (`tube.io`); must hold "converged" (bool) and "expert_calls" (what the tube cost the
    expert). The store records the tube's own `coordinates` there."""
    extras: dict = dataclasses.field(default_factory=dict)
    """Arrays saved in the tube file beside it (e.g. GoTube's per-step coverage)."""
    farthest: np.ndarray | None = None
    """(T, dim) the farthest sample per slice, for the volume figure; None where the source has none."""


class TubeSource(abc.ABC):
    """A tube construction (see the module docstring)."""

    name: str = ""

    @abc.abstractmethod
    def record(self, request: TubeRequest) -> dict:
        """What determines the tube, as JSON-ready values (hashed into the stored tube's `settings_hash`)."""

    @abc.abstractmethod
    def build(self, request: TubeRequest) -> BuiltTube:
        """Build the tube (CoverageWarning where its bound falls short: recorded in its metadata's warnings)."""

    def identity(self) -> dict:
        """What this source adds to its cells' ids (JSON-ready); {} adds nothing (the default source)."""
        return {"name": self.name}


@dataclasses.dataclass(frozen=True, kw_only=True)
class GoTubeSource(TubeSource):
    """The GoTube-style tube of the expert's closed loop (`experiments.expert_tube.build_tube`)."""

    settings: Any
    """A `GoTubeConfig` (or a subclass: the sweep's `TubeSettings`; only its GoTube fields are used)."""
    action_noise: float = 0.0
    """σ of the noise on the expert's executed actions in the rollouts (the noisy expert's tube), 0: none."""
    name: str = DEFAULT_SOURCE

    def record(self, request: TubeRequest) -> dict:
        from tubedagger.experiments.expert_tube import settings_record

        return settings_record(request.resolved, self.settings, space=request.space, horizon=request.horizon,
                               seed=request.seed, action_noise=self.action_noise)

    def build(self, request: TubeRequest) -> BuiltTube:
        from tubedagger.experiments.expert_tube import build_tube

        tube, report, metadata = build_tube(request.resolved, self.settings, space=request.space,
                                            horizon=request.horizon, seed=request.seed,
                                            progress_fn=request.progress_fn, action_noise=self.action_noise)
        return BuiltTube(tube=tube, metadata=metadata, farthest=report.farthest,
                         extras={"farthest": report.farthest, "coverage": report.coverage, "scale": report.scale,
                                 "per_step_radius": report.per_step_radius})

    def identity(self) -> dict:
        return {}  # the sweep's cell ids already hold every [tube] field


class RecordedSource(TubeSource):
    """A tube from recorded trajectories of the sweep's env (`tube.recorded.recorded_tube`)."""

    name = "recorded"

    def __init__(self, *, recordings: str | None = None, **options):
        from tubedagger.tube.recorded import MINARI_PREFIX, RecordedTubeConfig

        if not isinstance(recordings, str) or not recordings:
            raise ValueError(f"tube source 'recorded': recordings = {recordings!r}; allowed: a recordings .npz "
                             "path or 'minari:DATASET_ID'")
        if not recordings.startswith(MINARI_PREFIX) and not Path(recordings).is_file():
            raise ValueError(f"tube source 'recorded': recordings {recordings}: no such file")
        fixed = sorted({"space", "with_action"} & set(options))
        if fixed:
            raise ValueError(f"tube source 'recorded': {fixed[0]} is the sweep's tube variant (tube_variants), "
                             "not an option of the source")
        allowed = {f.name for f in dataclasses.fields(RecordedTubeConfig)} - {"space", "with_action"}
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise ValueError(f"tube source 'recorded': unknown option {unknown[0]!r}; allowed: recordings, "
                             f"{', '.join(sorted(allowed))}")
        RecordedTubeConfig(**options)  # every value checked now, before anything runs
        self.recordings, self.options = recordings, dict(options)
        self._digest = None

    def config(self, space: str):
        from tubedagger.tube.recorded import RecordedTubeConfig

        if space == "state":
            return RecordedTubeConfig(**self.options, space="state")
        return RecordedTubeConfig(**self.options, with_action=space == "obs+action")

    def digest(self) -> str:
        """The recordings' sha256 (a Minari id stands for itself), taken once."""
        if self._digest is None:
            from tubedagger.tube.recorded import MINARI_PREFIX

            path = self.recordings
            self._digest = path if path.startswith(MINARI_PREFIX) else hashlib.sha256(Path(path).read_bytes()).hexdigest()
        return self._digest

    def record(self, request: TubeRequest) -> dict:
        return {"env": request.env_name, "variant": request.space, "source": self.name,
                "recordings": self.digest(), "recorded": dataclasses.asdict(self.config(request.space))}

    def build(self, request: TubeRequest) -> BuiltTube:
        from tubedagger.tube.recorded import read_recordings, recorded_tube

        rec = read_recordings(self.recordings)
        recorded_env = rec.metadata.get("env")
        if recorded_env not in (None, request.env_name):
            raise ValueError(f"tube source 'recorded': {self.recordings} records env {recorded_env!r}, but the sweep "
                             f"runs {request.env_name!r}; allowed: recordings of {request.env_name!r}")
        tube, metadata = recorded_tube(rec, self.config(request.space))
        metadata.update(env=request.env_name, variant=request.space)
        return BuiltTube(tube=tube, metadata=metadata)

    def identity(self) -> dict:
        return {"name": self.name, "recordings": self.digest(), **self.options}


SOURCES: dict[str, Callable[..., TubeSource]] = {}
"""Source name -> factory(**options) -> TubeSource."""


def register_tube_source(name: str, factory: Callable[..., TubeSource], *, overwrite: bool = False) -> None:
    """Make `name` a tube source of sweep files: `[tube] source = {name = NAME, option = value, ...}` builds
    `factory(**options)`. ValueError for a name already taken, unless `overwrite`."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"tube source name {name!r}; allowed: a non-empty name without ':'")
    if name in SOURCES and not overwrite:
        raise ValueError(f"tube source {name!r} is already registered; pass overwrite=True to replace it")
    SOURCES[name] = factory


register_tube_source(RecordedSource.name, RecordedSource)


def source_spec(value) -> dict:
    """A `[tube] source` value as its canonical table {"name": ..., option: value, ...}; ValueError naming what
    is allowed."""
    if isinstance(value, str):
        spec = {"name": value}
    elif isinstance(value, dict) and isinstance(value.get("name"), str):
        spec = dict(value)
    else:
        raise ValueError(f"tube.source = {value!r}; allowed: a source name, or a table {{name = ..., options}}")
    name = spec["name"]
    if name != DEFAULT_SOURCE and name not in SOURCES and ":" not in name:
        raise ValueError(f"tube.source {name!r} is not a tube source; allowed: {', '.join(known_sources())}, or "
                         "'module:factory'")
    if name == DEFAULT_SOURCE and len(spec) > 1:
        raise ValueError(f"tube.source 'gotube' takes no options (its settings are the [tube] table's fields); "
                         f"got {', '.join(sorted(set(spec) - {'name'}))}")
    return spec


def known_sources() -> list[str]:
    return [DEFAULT_SOURCE, *sorted(SOURCES)]


def make_source(spec: dict) -> TubeSource:
    """The source a canonical `source_spec` names (not the default: that one is `gotube_source`)."""
    name, options = spec["name"], {k: v for k, v in spec.items() if k != "name"}
    factory = SOURCES.get(name) or _imported(name)
    try:
        source = factory(**options)
    except TypeError as error:
        raise ValueError(f"tube source {name!r}: {error}") from None
    if not isinstance(source, TubeSource):
        raise ValueError(f"tube source {name!r} made a {type(source).__name__}; allowed: a TubeSource "
                         "(tubedagger.experiments.tube_sources)")
    return source


def _imported(name: str) -> Callable[..., TubeSource]:
    module, _, attr = name.partition(":")
    try:
        factory = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"tube source {name!r} cannot be imported ({error}); allowed: "
                         f"{', '.join(known_sources())}, or an importable 'module:factory'") from None
    if not callable(factory):
        raise ValueError(f"tube source {name!r} is not callable")
    return factory


__all__ = ["BuiltTube", "DEFAULT_SOURCE", "GoTubeSource", "RecordedSource", "SOURCES", "TubeRequest", "TubeSource",
           "known_sources", "make_source", "register_tube_source", "source_spec"]
