"""Sweep configuration: which env, expert, tube, algorithms, their parameters, seeds and budget.

A sweep file is TOML (`.toml`) or YAML (`.yaml`/`.yml`) with the fields of
`SweepConfig`. Every algorithm comes from the registry
(`tubedagger.loop.algorithms`): its static options and its traced
parameters are the registry's, so a new gate is sweepable without touching
this module. Every key and every cell's parameters are checked when the
config is built, before anything runs: an unknown key or a bad value is an
error naming it and what is allowed. Example (the nav2d preset, abridged):

    name = "nav2d"
    env = "nav2d"
    seeds = [0, 1, 2, 3, 4]
    algorithms = ["tube", "lazy", "ensemble", "dagger", "bc"]
    tube_variants = ["obs"]

    [thresholds]            # (beta_minus, beta_plus) grids, one cell per pair
    tube = [[0.9, 1.0], [0.5, 0.8], [0.8, 1.0], [0.7, 0.9]]

    [params.lazy]           # an algorithm's traced parameters, over its defaults
    tau_sup = 0.01

    [options.ensemble]      # an algorithm's static options (they change the program)
    members = 5

    [options.tube]          # the tube gate's time alignment (tubedagger.tube.align): a name,
    aligner = { name = "window", w = 8, slack = 0.05 }    # or a table with its parameters

    [loop_params]           # the loop's own floats
    sigma = 0.1

    [tube]
    gamma = 0.2

    [loop]
    iterations = 10

An algorithm with a threshold grid runs one cell per pair; one without runs
once with its parameters. β− and β+ are set by one route only: a grid in
`thresholds`, or fixed values in `params`, never both.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import tomllib
from pathlib import Path
from typing import Any

from tubedagger.experiments.spec import ExperimentSpec, check_list
from tubedagger.loop.config import LoopConfig
from tubedagger.tube.config import GoTubeConfig

TUBE_VARIANTS = ("obs", "obs+action", "state")
"""Tube over observations, over observations + the novice's proposed action (the paper's two variants), or
over the env's physical state (q, qd), root position included (the paper's figure files say `tube_q+qd`)."""
AUTO = "auto"
"""`[tube] construction = "auto"` and its tube variant: the tube one rule chooses (`experiments.auto_tube`)."""
PAPER_TUBE_VARIANTS = ("obs", "obs+action")
"""The two variants of the paper's tables (its presets run both)."""

# The paper's threshold grids (appendix tables): the LazyDAgger sweep of the paper
# thresholds the action distance to the expert, which is the `distance` gate here.
PAPER_DISTANCE_GRID = ((0.1, 1.0), (0.1, 0.5), (0.5, 1.0), (1.0, 3.0), (2.0, 5.0))
PAPER_TUBE_GRID = ((0.9, 1.0), (0.5, 0.8), (0.8, 1.0), (0.7, 0.9))
THRESHOLD_NAMES = ("beta_minus", "beta_plus")


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeSettings(GoTubeConfig):
    """How the sweep's tube is computed: every `GoTubeConfig` field (the paper's
    gamma 0.2, r0 0.1, batch 512, PCA metric by default; mu 1.0, the radius the claim needs), plus its horizon."""

    horizon: int | None = None
    """Tube steps; None: the loop's episode length."""
    action_noise: float | None = None
    """σ of Gaussian noise on the expert's executed actions in the tube's rollouts (reset starts only). The
    loop's supervisor mode executes a* + σz. None (the default): the sweep's own σ (`loop_params.sigma`,
    0.1 by default) for reset starts, the tube that bounds the states the noisy expert visits (the measured
    best construction, BENCHMARKS-HISTORY.md "Which tube"); 0 for sphere or ball starts, whose samples carry no noise
    key. 0 (the paper's) bounds the deterministic expert only."""
    source: str | dict | None = None
    """The tube's construction (`experiments.tube_sources`): None or "gotube" (the default: the noisy expert's
    GoTube tube, from this table's fields), "recorded" with its options ({name = "recorded", recordings =
    "demos.npz", quantile = "max"}), a registered source's name, or 'module:factory'. Kept as its canonical
    table; the source is built (its options checked) here, once."""

    construction: str | None = None
    """None: the tube this table describes. "auto": one rule picks the tube's space, its radius and the gate's
    (β−, β+) from the expert and a BC novice alone, before the loop runs (`experiments.auto_tube`); the sweep's
    tube variant is then "auto", and the tube gate's thresholds default to the rule's."""

    def __post_init__(self):
        super().__post_init__()
        if self.construction not in (None, "auto"):
            raise ValueError(f"tube.construction = {self.construction!r}; allowed: \"auto\" (one rule picks the tube "
                             "and the thresholds), or none (the tube this table describes)")
        if self.construction == "auto" and self.source not in (None, "gotube", {"name": "gotube"}):
            raise ValueError(f"tube.construction = \"auto\" builds its own candidates; tube.source = "
                             f"{self.source!r} cannot be given with it")
        if self.source is not None:
            from tubedagger.experiments.tube_sources import DEFAULT_SOURCE, make_source, source_spec

            spec = source_spec(self.source)  # ValueError "tube.source ...": in the file's words already
            # The default named: the same tube, so the same cells and config as leaving it out.
            object.__setattr__(self, "source", None if spec == {"name": DEFAULT_SOURCE} else spec)
            if self.source is not None:
                object.__setattr__(self, "_source", make_source(spec))  # not a field: equality ignores it
        noise = self.action_noise
        if noise is not None and (isinstance(noise, bool) or not isinstance(noise, (int, float))
                                  or not math.isfinite(noise) or noise < 0):
            raise ValueError(f"tube.action_noise = {noise!r}; allowed: a finite number >= 0, or none (the loop's "
                             "sigma for reset starts)")
        if self.horizon is not None and (isinstance(self.horizon, bool) or not isinstance(self.horizon, int)
                                         or self.horizon < 1):
            raise ValueError(f"tube.horizon = {self.horizon!r}; allowed: an int >= 1, or none (the episode length)")

    def to_dict(self) -> dict:
        """The table's fields; `source` only where it is not the default, so the ids and config files of
        sweeps written before sources existed stay as they were."""
        out = dataclasses.asdict(self)
        for field in ("source", "construction"):
            if out[field] is None:
                del out[field]
        return out

    def tube_source(self, sigma: float):
        """The `TubeSource` this table names, in a loop of noise `sigma` (`experiments.tube_sources`)."""
        from tubedagger.experiments.tube_sources import GoTubeSource

        if self.source is None:
            return GoTubeSource(settings=self, action_noise=self.noise_for(sigma))
        return self._source

    def noise_for(self, sigma: float) -> float:
        """The σ the tube's rollouts use in a loop of noise `sigma` (see `action_noise`)."""
        if self.action_noise is not None:
            return float(self.action_noise)
        return float(sigma) if (self.initial_set or "reset") == "reset" else 0.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepConfig(ExperimentSpec):
    """One sweep: every (algorithm, tube variant, parameter setting) cell over every seed (the fields an
    `ExperimentSpec` shares with a host run, then the sweep's own)."""

    name: str
    """Name of the sweep (a label in the results)."""
    env: str
    """Environment name (see `tubedagger envs`)."""
    expert: str | None = None
    """Expert checkpoint path, or 'module:attr' of a policy expert (`experts.policy_expert`: any jittable JAX
    policy, or a factory of one taking the env); None: the shipped expert (nav2d, inverted_pendulum)."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Seeds of the runs (the paper: 5)."""
    algorithms: tuple[str, ...] = ("tube", "lazy", "ensemble", "dagger", "bc")
    """Algorithms to run: names in the registry (`tubedagger.loop.ALGORITHMS`)."""
    thresholds: dict = dataclasses.field(default_factory=dict)
    """algorithm -> ((beta_minus, beta_plus), ...): a grid, for algorithms whose parameters include both."""
    tube_variants: tuple[str, ...] = ("obs",)
    """Tube variants for algorithms built from a tube; see TUBE_VARIANTS."""
    tube: TubeSettings = TubeSettings()
    """Tube settings."""
    loop: LoopConfig = LoopConfig()
    """The loop's static settings (iterations, episode_length, eval_episodes, train_steps, ...): a
    `LoopConfig`, or a table of its fields (a sweep file's `[loop]`), checked and kept as a LoopConfig."""
    loop_params: dict = dataclasses.field(default_factory=dict)
    """LoopParams fields shared by every cell (sigma)."""
    novice: str | None = None
    """Keep each cell's trained novice as an expert-format checkpoint in RUN_DIR/novices/<cell label>/:
    "final" (the last active iteration's) or "best" (the best evaluation's); None keeps none. Cells of
    ensemble gates (members > 1) keep none: an ensemble's mean is not one network."""
    certify: bool = False
    """After the cells, certify the best cell that kept its novice against the expert's tube
    (`experiments.certify_run`); needs `novice` and an algorithm built from a tube."""
    unsafe: list | None = None
    """Unsafe boxes [[lo_1, .., lo_k, hi_1, .., hi_k], ...] over the first k observation entries: every cell
    counts its collection steps in a box, and (tube gates) whose compared slice meets one (`make_run(unsafe=)`:
    collect/unsafe_states, collect/unsafe_slices, run/unsafe_*). None: no check."""

    def __post_init__(self):
        from tubedagger.envs.registry import env_spec
        from tubedagger.loop import LoopParams, get_algorithm

        if not isinstance(self.env, str) or not self.env:
            raise ValueError(f"env = {self.env!r}; allowed: a non-empty string")
        super().__post_init__()  # name, seeds, algorithms, the params and options tables, novice
        algorithms = self.algorithms
        env_spec(self.env)  # unknown env: ValueError naming the valid ones
        if self.expert is not None and not isinstance(self.expert, str):
            raise ValueError(f"expert = {self.expert!r}; allowed: a checkpoint path or 'module:attr' of a policy "
                             "expert (a string), or none")
        if not isinstance(self.tube, TubeSettings):
            raise ValueError(f"tube = {self.tube!r}; allowed: a table of TubeSettings fields")
        variants = check_list("tube_variants", self.tube_variants)
        if self.tube.construction == AUTO:
            if variants not in (("obs",), (AUTO,)):
                raise ValueError(f"tube_variants = {list(variants)} with tube.construction = \"auto\", which chooses "
                                 "the tube's space itself; leave tube_variants out")
            variants = (AUTO,)
        for variant in variants:
            if variant not in TUBE_VARIANTS and not (variant == AUTO and self.tube.construction == AUTO):
                raise ValueError(f"unknown tube variant {variant!r}; allowed: {', '.join(TUBE_VARIANTS)} (and "
                                 "\"auto\" with tube.construction = \"auto\")")
        if not variants:
            raise ValueError(f"tube_variants is empty; allowed: {', '.join(TUBE_VARIANTS)}")
        object.__setattr__(self, "tube_variants", variants)
        object.__setattr__(self, "thresholds", self._grids(algorithms))
        if self.tube.construction == AUTO:
            self._auto_thresholds(algorithms)
        self._one_route_for_beta()
        object.__setattr__(self, "options", _canonical_aligners(self.options))
        object.__setattr__(self, "loop", _loop_config(self.loop))
        _check_keys("loop_params", self.loop_params, LoopParams.field_names())
        if not isinstance(self.certify, bool):
            raise ValueError(f"certify = {self.certify!r}; allowed: true or false")
        if self.certify and self.novice is None:
            raise ValueError("certify = true needs novice = \"final\" or \"best\" (the novice to certify)")
        if self.unsafe is not None:
            from tubedagger.loop.run import check_unsafe

            try:
                boxes = check_unsafe(self.unsafe, env_spec(self.env).obs_size)
            except ValueError as error:
                raise ValueError(f"unsafe: {error}") from None
            object.__setattr__(self, "unsafe", [[float(v) for v in row] for row in boxes])
        if self.certify and not any(get_algorithm(a).needs_tube for a in algorithms):
            raise ValueError(f"certify = true needs an algorithm built from a tube (tube); algorithms are "
                             f"{', '.join(algorithms)}")
        try:
            loop_params = LoopParams(**self.loop_params)
        except ValueError as error:
            raise ValueError(str(error).replace("LoopParams.", "[loop_params] ", 1)) from None
        for algorithm in algorithms:  # every cell's parameters and options, before anything runs
            if not get_algorithm(algorithm).gate.interactive and self.loop.expert_episodes == 0:
                raise ValueError(f"algorithm {algorithm!r} learns from the expert demonstrations only, but "
                                 "loop.expert_episodes = 0; allowed: expert_episodes >= 1")
        self._build_run_params(loop_params, self._in_tables)  # in the file's words: the table holding a bad value

    def _auto_thresholds(self, algorithms: tuple[str, ...]) -> None:
        """Under construction "auto", the (β−, β+) of each algorithm built from a tube that sets neither by a grid
        nor in its params: the rule's (`experiments.auto_tube.AUTO_PAIR`); certify is refused (the novice's
        tube is built with the expert tube's GoTube settings, and the chosen tube is recalibrated)."""
        from tubedagger.experiments.auto_tube import AUTO_PAIR
        from tubedagger.loop import get_algorithm

        if self.certify:
            raise ValueError("certify = true with tube.construction = \"auto\": the certificate rebuilds the expert "
                             "tube's GoTube construction, which a recalibrated tube is not; allowed: certify = false")
        params = {name: dict(table) for name, table in self.params.items()}
        for algorithm in algorithms:
            given = params.get(algorithm, {})
            if (get_algorithm(algorithm).needs_tube and get_algorithm(algorithm).thresholds
                    and algorithm not in self.thresholds and not {"beta_minus", "beta_plus"} & set(given)):
                params[algorithm] = {**given, "beta_minus": AUTO_PAIR[0], "beta_plus": AUTO_PAIR[1]}
        object.__setattr__(self, "params", params)

    def _in_tables(self, message: str, algorithm: str) -> str:
        """`TubeParams.beta_plus = inf; ...` -> `[params.tube] beta_plus = inf; ...` (or `[thresholds] tube: ...`
        for a value of the threshold grid)."""
        import re

        found = re.match(r"(\w+Params)[.:] ?(\w+)", message)
        if found is None:
            return f"algorithm {algorithm!r}: {message}"
        field = found.group(2)
        table = f"[params.{algorithm}] " if field in self.params.get(algorithm, {}) else f"[thresholds] {algorithm}: "
        return table + message[len(found.group(1)) + 1:].lstrip()

    def _grids(self, algorithms: tuple[str, ...]) -> dict:
        from tubedagger.loop import get_algorithm

        if not isinstance(self.thresholds, dict):
            raise ValueError(f"thresholds must be a table algorithm -> [[beta_minus, beta_plus], ...], got {self.thresholds!r}")
        grids = {}
        for algorithm, grid in self.thresholds.items():
            if algorithm not in algorithms:
                raise ValueError(f"thresholds for {algorithm!r}, which is not in algorithms {list(algorithms)}")
            if not get_algorithm(algorithm).thresholds:
                takes = [a for a in algorithms if get_algorithm(a).thresholds]
                raise ValueError(f"thresholds for {algorithm!r}, which has no (beta_minus, beta_plus); "
                      f"allowed: {', '.join(takes) or 'none of the chosen algorithms'}")
            pairs = []
            for pair in check_list(f"thresholds.{algorithm}", grid):
                if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                    raise ValueError(f"thresholds.{algorithm} entry {pair!r}; expected [beta_minus, beta_plus]")
                low, high = (_real(f"thresholds.{algorithm} entry", v) for v in pair)
                if low > high:
                    raise ValueError(f"thresholds.{algorithm} has beta_minus = {low:g} > beta_plus = {high:g}; "
                          "allowed: beta_minus <= beta_plus")
                pairs.append((low, high))
            if not pairs:
                raise ValueError(f"thresholds.{algorithm} is empty; give at least one [beta_minus, beta_plus]")
            if len(set(pairs)) != len(pairs):
                raise ValueError(f"thresholds.{algorithm} lists a pair twice: {[list(p) for p in pairs]}")
            grids[algorithm] = tuple(pairs)
        return grids

    def _one_route_for_beta(self) -> None:
        for algorithm, values in self.params.items():
            if algorithm in self.thresholds:
                both = sorted(set(values) & set(THRESHOLD_NAMES))
                if both:
                    raise ValueError(f"params.{algorithm}.{both[0]} and thresholds.{algorithm} both set β; "
                          "use one route: the grid in thresholds, or fixed values in params")

    def settings(self, algorithm: str) -> list[dict[str, float]]:
        """The parameter settings of an algorithm's cells: its fixed params, with each grid pair if it has a grid."""
        fixed = dict(self.params.get(algorithm, {}))
        grid = self.thresholds.get(algorithm)
        if grid is None:
            return [fixed]
        return [{**fixed, "beta_minus": low, "beta_plus": high} for low, high in grid]

    def loop_config(self, algorithm: str) -> LoopConfig:
        """The LoopConfig of one algorithm, with the registry's requirements (DAgger labels every visited state)."""
        from tubedagger.loop import get_algorithm

        return get_algorithm(algorithm).loop_config(self.loop)

    def to_dict(self) -> dict:
        """A JSON-serialisable dict that `sweep_from_dict` turns back into this config."""
        out = dataclasses.asdict(self)
        out["loop"] = loop_table(self.loop)
        out["thresholds"] = {k: [list(p) for p in v] for k, v in self.thresholds.items()}
        for name, default in (("novice", None), ("certify", False), ("unsafe", None)):  # absent when unused: older run folders resume
            if out[name] == default:
                del out[name]
        out["tube"] = self.tube.to_dict()
        return json.loads(json.dumps(out))


def _loop_config(loop) -> LoopConfig:
    """A sweep's `loop`: a LoopConfig as it is, or a table of its fields checked in the file's words."""
    if isinstance(loop, LoopConfig):
        return loop
    _check_keys("loop", loop, [f.name for f in dataclasses.fields(LoopConfig)])
    try:
        return LoopConfig(**loop)
    except ValueError as error:  # in the file's words: the table and key, not the dataclass field
        raise ValueError(str(error).replace("LoopConfig.", "[loop] ", 1)) from None


def loop_table(loop: LoopConfig) -> dict:
    """The fields of `loop` that differ from LoopConfig's defaults (a sweep file's `[loop]` table, and what
    config.json records: a file that names a default and one that leaves it out are one sweep)."""
    default = LoopConfig()
    return {f.name: getattr(loop, f.name) for f in dataclasses.fields(LoopConfig)
            if getattr(loop, f.name) != getattr(default, f.name)}


def _canonical_aligners(options: dict) -> dict:
    """`options` with each `aligner` option as its canonical table {"name": ..., every parameter}.

    An aligner is part of a cell's identity (`sweep.plan` hashes the options): "window" and
    {name = "window", w = 8} then name the same cells. The default "step" is dropped, so cells
    that name it keep the ids of cells that do not. Bad names and values raise ValueError here,
    before anything runs.
    """
    from tubedagger.tube.align import aligner_spec

    out = {}
    for algorithm, values in options.items():
        values = dict(values)
        if "aligner" in values:
            try:
                spec = aligner_spec(values["aligner"])
            except ValueError as error:
                raise ValueError(f"options.{algorithm}.aligner: {error}") from None
            if spec == {"name": "step"}:
                del values["aligner"]
            else:
                values["aligner"] = spec
        out[algorithm] = values
    return out


def with_aligner(config: SweepConfig, aligner) -> SweepConfig:
    """`config` with `aligner` (a name, "name:p=v,...", a table or an aligner) for every algorithm whose gate
    has an aligner option; ValueError when none of its algorithms has one."""
    from tubedagger.loop import get_algorithm
    from tubedagger.tube.align import aligner_spec, parse_aligner

    spec = parse_aligner(aligner) if isinstance(aligner, str) else aligner_spec(aligner)
    takers = [a for a in config.algorithms if "aligner" in get_algorithm(a).option_names]
    if not takers:
        raise ValueError(f"aligner {spec['name']!r} given, but no algorithm of the sweep ({', '.join(config.algorithms)}) "
                         "has an aligner option; allowed with: tube")
    options = {**config.options, **{a: {**config.options.get(a, {}), "aligner": spec} for a in takers}}
    return dataclasses.replace(config, options=options)


def _real(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or math.isnan(value):
        raise ValueError(f"{where} {value!r}; allowed: a number")
    return float(value)


def _check_keys(where: str, given: dict, allowed) -> None:
    if not isinstance(given, dict):
        raise ValueError(f"{where} must be a table of keys, got {type(given).__name__}")
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r} in {where}; allowed: {', '.join(sorted(allowed))}")


def sweep_from_dict(data: dict) -> SweepConfig:
    """Build a SweepConfig from parsed TOML/YAML, checking every key."""
    if not isinstance(data, dict):
        raise ValueError(f"a sweep config is a table of keys, got {type(data).__name__}")
    top = [f.name for f in dataclasses.fields(SweepConfig)]
    if "hparams" in data:
        raise ValueError("unknown key 'hparams' in the sweep config: the β grid goes in [thresholds], an algorithm's "
              "parameters in [params.<algorithm>], sigma in [loop_params]")
    _check_keys("the sweep config", data, top)
    for required in ("name", "env"):
        if required not in data:
            raise ValueError(f"the sweep config lacks {required!r}; required keys: name, env")
    tube = data.get("tube", {})
    _check_keys("tube", tube, [f.name for f in dataclasses.fields(TubeSettings)])
    try:
        settings = TubeSettings(**tube)
    except ValueError as error:  # in the file's words: the table, then the key
        message = str(error)
        raise ValueError(message if message.startswith("tube.") else f"[tube] {message}") from None
    return SweepConfig(**{**data, "tube": settings})


def load_sweep_config(path: str | Path) -> SweepConfig:
    """Read a sweep from a .toml, .yaml or .yml file, or a preset name (see PRESETS)."""
    if str(path) in PRESETS:
        return PRESETS[str(path)]
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no sweep config at {path}; give a .toml/.yaml file or a preset: {', '.join(PRESETS)}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(f"{path} is not a text file ({error.reason} at byte {error.start}); allowed: a .toml or "
                         ".yaml sweep config") from None
    if path.suffix == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"{path} is not valid TOML: {' '.join(str(error).split())}") from None
    elif path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:  # its message spans lines (the mark, a caret): one line here
            raise ValueError(f"{path} is not valid YAML: {' '.join(str(error).split())}") from None
    else:
        raise ValueError(f"{path} has suffix {path.suffix!r}; allowed: .toml, .yaml, .yml")
    return sweep_from_dict(data)


NAV2D_FIGURE_PAIR = (0.2, 0.7)
"""The (β−, β+) boundaries of the paper's nav2d figure."""


STATE_TUBE_ENVS = ("ant", "halfcheetah")
"""Envs whose observations leave out the root position, where the presets also run a tube over the physical
state: on halfcheetah it was the only tube construction measured near the baselines' reward (at μ 1.1), on ant it
matched the observation tube (BENCHMARKS-HISTORY.md "Which tube", 2026-12-17 and 2026-12-21)."""


def _paper_preset(env: str, *, expert: str | None = None, **loop: Any) -> SweepConfig:
    tube_grid = PAPER_TUBE_GRID + ((NAV2D_FIGURE_PAIR,) if env == "nav2d" else ())
    return SweepConfig(
        name=f"{env}-paper", env=env, expert=expert,
        # The paper's "LazyDAgger" column read both ways: the distance oracle and LazyDAgger's classifier with
        # (β_H, β_R) = (β+, β−), each over its distance grid.
        algorithms=("tube", "lazy", "lazy-distance", "ensemble", "distance", "dagger", "bc"),
        thresholds={"tube": tube_grid, "distance": PAPER_DISTANCE_GRID, "lazy-distance": PAPER_DISTANCE_GRID},
        tube_variants=PAPER_TUBE_VARIANTS + (("state",) if env in STATE_TUBE_ENVS else ()), loop=loop,
        # The GoTube defaults: starts from the env's reset distribution, the joint
        # (whole-trajectory) order-statistics bound (see tubedagger.tube.gotube).
        tube=TubeSettings(),
    )


PRESETS: dict[str, SweepConfig] = {
    "nav2d": _paper_preset("nav2d", iterations=10),
    "inverted_pendulum": _paper_preset("inverted_pendulum", iterations=10),
    # Beyond inverted_pendulum the novice sees the observations scaled by the expert's statistics (a Brax PPO
    # checkpoint carries them): measured on inverted_double_pendulum, every gate fails on the raw observations
    # (best rewards 1366-2022, 0-1 of 5 solved, against 8524-9360 with the expert's statistics; BENCHMARKS-HISTORY.md
    # "The novice's inputs"). Privileged, and said so in docs/experiments.md; the loop's default stays without it.
    **{env: _paper_preset(env, iterations=20, obs_normalizer="expert") for env in (
        "inverted_double_pendulum", "ant", "halfcheetah", "humanoid", "humanoidstandup", "pusher", "reacher",
        "hopper")},
}
"""The paper's sweeps by env name: its threshold grids (nav2d also its figure's (0.2, 0.7)),
both tube variants (ant and halfcheetah also the state tube, `STATE_TUBE_ENVS`), 5 seeds, the paper's
gamma and batch (mu 1.0: the radius the claim needs), with tubes from the reset distribution under the joint order-statistics bound. Envs
without a shipped expert need `expert` (a checkpoint path: `tubedagger sweep ENV --expert PATH`)."""
