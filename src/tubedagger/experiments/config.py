"""Sweep configuration: which env, expert, tube, algorithms, thresholds, seeds and budget.

A sweep file is TOML (`.toml`) or YAML (`.yaml`/`.yml`) with the fields of
`SweepConfig`; the tables `tube`, `loop` and `hparams` map onto
`TubeSettings`, `tubedagger.loop.LoopConfig` and `tubedagger.loop.HParams`.
Every key is checked: an unknown one is an error naming it and the allowed
keys. Example (the nav2d preset, abridged):

    name = "nav2d"
    env = "nav2d"
    seeds = [0, 1, 2, 3, 4]
    algorithms = ["tube", "lazy", "ensemble", "dagger", "bc"]
    tube_variants = ["obs"]

    [thresholds]
    tube = [[0.9, 1.0], [0.5, 0.8], [0.8, 1.0], [0.7, 0.9]]

    [tube]
    gamma = 0.2
    mu = 1.1
    radius = 0.1

    [loop]
    iterations = 10

Thresholds are (beta_minus, beta_plus) pairs for the algorithms with
hysteresis on a score (tube, distance, ensemble); an algorithm without an
entry runs once with its gate's documented defaults.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any

from tubedagger.tube.gotube import GoTubeConfig

ALGORITHMS = ("tube", "lazy", "safe", "ensemble", "distance", "dagger", "bc")
THRESHOLD_ALGORITHMS = ("tube", "distance", "ensemble")
"""Algorithms whose doubt is compared with (beta_minus, beta_plus)."""
TUBE_VARIANTS = ("obs", "obs+action")
"""Tube over observations, or over observations + the novice's proposed action (the paper's two variants)."""

# The paper's threshold grids (appendix tables): the LazyDAgger sweep of the paper
# thresholds the action distance to the expert, which is the `distance` gate here.
PAPER_DISTANCE_GRID = ((0.1, 1.0), (0.1, 0.5), (0.5, 1.0), (1.0, 3.0), (2.0, 5.0))
PAPER_TUBE_GRID = ((0.9, 1.0), (0.5, 0.8), (0.8, 1.0), (0.7, 0.9))


def _fail(message: str) -> None:
    raise ValueError(message)


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeSettings(GoTubeConfig):
    """How the sweep's tube is computed: every `GoTubeConfig` field (the paper's
    gamma 0.2, mu 1.1, r0 0.1, batch 512, PCA metric by default), plus its horizon."""

    horizon: int | None = None
    """Tube steps; None: the loop's episode length."""

    def gotube(self) -> GoTubeConfig:
        """The GoTube settings alone."""
        return GoTubeConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(GoTubeConfig)})


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepConfig:
    """One sweep: every (algorithm, tube variant, thresholds) cell over every seed."""

    name: str
    """Name of the sweep (a label in the results)."""
    env: str
    """Environment name (see `tubedagger envs`)."""
    expert: str | None = None
    """Expert checkpoint path; None: the shipped expert (nav2d, inverted_pendulum)."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Seeds of the runs (the paper: 5)."""
    algorithms: tuple[str, ...] = ("tube", "lazy", "ensemble", "dagger", "bc")
    """Algorithms to run; see ALGORITHMS."""
    thresholds: dict = dataclasses.field(default_factory=dict)
    """algorithm -> ((beta_minus, beta_plus), ...) for THRESHOLD_ALGORITHMS."""
    tube_variants: tuple[str, ...] = ("obs",)
    """Tube variants for the tube algorithm; see TUBE_VARIANTS."""
    tube: TubeSettings = TubeSettings()
    """Tube settings."""
    loop: dict = dataclasses.field(default_factory=dict)
    """LoopConfig fields (iterations, episode_length, eval_episodes, train_steps, ...)."""
    hparams: dict = dataclasses.field(default_factory=dict)
    """HParams defaults shared by every cell (sigma, tau_sup, tau_auto, dagger_beta0, dagger_decay)."""

    def __post_init__(self):
        from tubedagger.envs.registry import env_spec
        from tubedagger.loop import HParams, LoopConfig

        env_spec(self.env)  # unknown env: ValueError naming the valid ones
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "algorithms", tuple(self.algorithms))
        object.__setattr__(self, "tube_variants", tuple(self.tube_variants))
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            _fail(f"seeds = {list(self.seeds)}; expected distinct integers, at least one")
        if not self.algorithms:
            _fail(f"algorithms is empty; allowed: {', '.join(ALGORITHMS)}")
        for algorithm in self.algorithms:
            if algorithm not in ALGORITHMS:
                _fail(f"unknown algorithm {algorithm!r}; allowed: {', '.join(ALGORITHMS)}")
        for variant in self.tube_variants:
            if variant not in TUBE_VARIANTS:
                _fail(f"unknown tube variant {variant!r}; allowed: {', '.join(TUBE_VARIANTS)}")
        grids = {}
        for algorithm, grid in dict(self.thresholds).items():
            if algorithm not in THRESHOLD_ALGORITHMS:
                _fail(f"thresholds for {algorithm!r}; only {', '.join(THRESHOLD_ALGORITHMS)} take (beta_minus, beta_plus)")
            pairs = []
            for pair in grid:
                if len(pair) != 2:
                    _fail(f"thresholds.{algorithm} entry {list(pair)}; expected [beta_minus, beta_plus]")
                low, high = float(pair[0]), float(pair[1])
                if low > high:
                    _fail(f"thresholds.{algorithm} has beta_minus = {low:g} > beta_plus = {high:g}; "
                          "allowed: beta_minus <= beta_plus")
                pairs.append((low, high))
            if not pairs:
                _fail(f"thresholds.{algorithm} is empty; give at least one [beta_minus, beta_plus]")
            grids[algorithm] = tuple(pairs)
        object.__setattr__(self, "thresholds", grids)
        _check_keys("loop", self.loop, [f.name for f in dataclasses.fields(LoopConfig)])
        _check_keys("hparams", self.hparams, [f.name for f in dataclasses.fields(HParams)])
        LoopConfig(**self.loop)  # validates the values
        HParams(**self.hparams)

    def loop_config(self, algorithm: str):
        """The LoopConfig of one algorithm (DAgger labels every visited state, as in Ross et al.)."""
        from tubedagger.loop import LoopConfig

        extra = {"label_all": True} if algorithm == "dagger" else {}
        return LoopConfig(**{**self.loop, **extra})

    def to_dict(self) -> dict:
        """A JSON-serialisable dict that `sweep_from_dict` turns back into this config."""
        out = dataclasses.asdict(self)
        out["thresholds"] = {k: [list(p) for p in v] for k, v in self.thresholds.items()}
        return json.loads(json.dumps(out))


def _check_keys(where: str, given: dict, allowed) -> None:
    if not isinstance(given, dict):
        _fail(f"{where} must be a table of keys, got {type(given).__name__}")
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        _fail(f"unknown key {unknown[0]!r} in {where}; allowed: {', '.join(sorted(allowed))}")


def sweep_from_dict(data: dict) -> SweepConfig:
    """Build a SweepConfig from parsed TOML/YAML, checking every key."""
    if not isinstance(data, dict):
        _fail(f"a sweep config is a table of keys, got {type(data).__name__}")
    top = [f.name for f in dataclasses.fields(SweepConfig)]
    _check_keys("the sweep config", data, top)
    for required in ("name", "env"):
        if required not in data:
            _fail(f"the sweep config lacks {required!r}; required keys: name, env")
    tube = data.get("tube", {})
    _check_keys("tube", tube, [f.name for f in dataclasses.fields(TubeSettings)])
    return SweepConfig(**{**data, "tube": TubeSettings(**tube)})


def load_sweep_config(path: str | Path) -> SweepConfig:
    """Read a sweep from a .toml, .yaml or .yml file, or a preset name (see PRESETS)."""
    if str(path) in PRESETS:
        return PRESETS[str(path)]
    path = Path(path)
    if not path.is_file():
        _fail(f"no sweep config at {path}; give a .toml/.yaml file or a preset: {', '.join(PRESETS)}")
    text = path.read_text()
    if path.suffix == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            _fail(f"{path} is not valid TOML: {error}")
    elif path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            _fail(f"{path} is not valid YAML: {error}")
    else:
        _fail(f"{path} has suffix {path.suffix!r}; allowed: .toml, .yaml, .yml")
    return sweep_from_dict(data)


def _paper_preset(env: str, *, expert: str | None = None, **loop: Any) -> SweepConfig:
    return SweepConfig(
        name=f"{env}-paper", env=env, expert=expert,
        algorithms=("tube", "lazy", "ensemble", "distance", "dagger", "bc"),
        thresholds={"tube": PAPER_TUBE_GRID, "distance": PAPER_DISTANCE_GRID},
        tube_variants=TUBE_VARIANTS, loop=loop,
        # GoTube's Lipschitz bound stalls on the Brax tasks (inverted_pendulum: coverage
        # bound 0.014 after 16384 samples, BENCHMARKS.md); the order bound needs one batch.
        tube=TubeSettings() if env == "nav2d" else TubeSettings(bound="order"),
    )


PRESETS: dict[str, SweepConfig] = {
    "nav2d": _paper_preset("nav2d", iterations=10),
    "inverted_pendulum": _paper_preset("inverted_pendulum", iterations=10),
    **{env: _paper_preset(env, iterations=20) for env in (
        "inverted_double_pendulum", "ant", "halfcheetah", "humanoid", "humanoidstandup", "pusher", "reacher",
        "hopper")},
}
"""The paper's sweeps by env name: its threshold grids, both tube variants, 5 seeds, the
paper's GoTube settings (Brax tasks with the order-statistics bound). Envs
without a shipped expert need `expert` (a checkpoint path: `tubedagger sweep ENV --expert PATH`)."""
