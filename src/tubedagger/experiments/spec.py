"""`ExperimentSpec`: what a sweep's `SweepConfig` and a host run's `HostRunSpec` share, checked once.

Both name seeds, registered algorithms, per-algorithm parameters and
options, and a novice to keep. Each value is checked here, with one message
for each mistake (naming the value and what is allowed), whichever spec the
user wrote; the two specs add what differs (a named env and a checkpoint, or
a Gymnasium id and a callable expert; a tube to build, or a tube file).
No jax is imported until an algorithm is looked up.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExperimentSpec:
    """The runs of one experiment: every algorithm over every seed, with its parameters and options."""

    name: str = "experiment"
    """The experiment's name (a label in the results: the store's `sweep` column)."""
    seeds: tuple[int, ...] = (0,)
    """Seeds of the runs, one run per algorithm (setting) and seed."""
    algorithms: tuple[str, ...] = ("tube",)
    """Registered algorithm names (`tubedagger.loop.ALGORITHMS`)."""
    params: dict = dataclasses.field(default_factory=dict)
    """algorithm -> {parameter: value}: fixed traced parameters over the gate's defaults."""
    options: dict = dataclasses.field(default_factory=dict)
    """algorithm -> {option: value}: static gate options (e.g. ensemble members, DAgger schedule)."""
    novice: str | None = None
    """"best" / "final": keep each single-novice gate's novice in RUN_DIR/novices/<cell label>/ (the expert
    checkpoint format; `tubedagger play` runs it); None keeps none."""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name = {self.name!r}; allowed: a non-empty string")
        algorithms, seeds = check_algorithms(self.algorithms), check_seeds(self.seeds)
        object.__setattr__(self, "algorithms", algorithms)
        object.__setattr__(self, "seeds", seeds)
        object.__setattr__(self, "params", check_per_algorithm("params", self.params, algorithms))
        object.__setattr__(self, "options", check_per_algorithm("options", self.options, algorithms))
        # Every algorithm's static options, checked once: a gate that needs no tube is built now and kept
        # (its option values checked by the gate itself), a tube gate's option names are checked, its values
        # when `gate` builds it with the tube.
        object.__setattr__(self, "_gates", built_gates(algorithms, self.options))  # not a field, as _run_params
        check_novice(self.novice)

    def gate(self, algorithm: str, tube=None):
        """The algorithm's gate with the spec's options: the one built when the spec was checked, or, for an
        algorithm built from a tube, built now with `tube`."""
        from tubedagger.loop import get_algorithm

        if algorithm in self._gates:
            return self._gates[algorithm]
        return get_algorithm(algorithm).make_gate(self.options.get(algorithm), tube=tube)

    def settings(self, algorithm: str) -> list[dict[str, float]]:
        """The parameter settings of an algorithm's runs: its fixed params (a sweep adds its threshold grid)."""
        return [dict(self.params.get(algorithm, {}))]

    def run_params(self, algorithm: str) -> list:
        """The `loop.RunParams` of each of `settings(algorithm)`, in that order: built once, when the spec is
        checked (`_build_run_params`); every plan and run consumes these objects."""
        return self._run_params[algorithm]

    def _build_run_params(self, loop_params, in_words=lambda message, algorithm: message) -> None:
        """Build and keep every algorithm's RunParams over `loop_params` (a `LoopParams`); a bad value raises
        ValueError with `in_words(message, algorithm)` (the spec's own words for where the value came from)."""
        from tubedagger.loop import RunParams, get_algorithm

        built = {}
        for algorithm in self.algorithms:
            entry = get_algorithm(algorithm)
            try:
                built[algorithm] = [RunParams(gate=entry.params(**setting), loop=loop_params)
                                    for setting in self.settings(algorithm)]
            except ValueError as error:
                raise ValueError(in_words(str(error), algorithm)) from None
        object.__setattr__(self, "_run_params", built)  # not a field: to_dict, equality and replace ignore it


def check_list(where: str, value) -> tuple:
    """`value` as a tuple; ValueError when it is no list (a string or a table)."""
    if isinstance(value, (str, bytes, dict)) or not isinstance(value, (list, tuple)):
        raise ValueError(f"{where} = {value!r}; allowed: a list")
    return tuple(value)


def check_seeds(seeds) -> tuple[int, ...]:
    """Distinct integers >= 0, at least one."""
    seeds = check_list("seeds", seeds)
    for seed in seeds:
        if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
            raise ValueError(f"seeds entry {seed!r}; allowed: integers >= 0")
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds = {list(seeds)}; expected distinct integers, at least one")
    return seeds


def check_algorithms(algorithms) -> tuple[str, ...]:
    """Distinct registered algorithm names, at least one (an unknown name: the error lists the registered)."""
    from tubedagger.loop import get_algorithm

    algorithms = check_list("algorithms", algorithms)
    if not algorithms:
        raise ValueError("algorithms is empty; give at least one registered algorithm")
    for algorithm in algorithms:
        get_algorithm(algorithm)
    if len(set(algorithms)) != len(algorithms):
        raise ValueError(f"algorithms = {list(algorithms)} lists one twice")
    return algorithms


def check_per_algorithm(what: str, table, algorithms: tuple[str, ...]) -> dict:
    """{algorithm: {name: value}} for `what` ("params", "options") of algorithms in `algorithms` only."""
    if not isinstance(table, dict):
        raise ValueError(f"{what} must be a table algorithm -> {{name: value}}, got {table!r}")
    out = {}
    for algorithm, values in table.items():
        if algorithm not in algorithms:
            raise ValueError(f"{what} for {algorithm!r}, which is not in algorithms {list(algorithms)}")
        if not isinstance(values, dict):
            raise ValueError(f"{what}.{algorithm} must be a table of name = value, got {values!r}")
        out[algorithm] = dict(values)
    return out


def built_gates(algorithms: tuple[str, ...], options: dict) -> dict:
    """{algorithm: its gate} for the algorithms that need no tube; the option names of the others checked."""
    from tubedagger.loop import get_algorithm

    gates = {}
    for algorithm in algorithms:
        entry = get_algorithm(algorithm)
        if entry.needs_tube:
            entry.check_options(options.get(algorithm))
        else:
            gates[algorithm] = entry.make_gate(options.get(algorithm))
    return gates


def check_novice(novice) -> None:
    """None, or one of `loop.novice.NOVICE_KEEP` ("best", "final")."""
    from tubedagger.loop.novice import NOVICE_KEEP

    if novice is not None and novice not in NOVICE_KEEP:
        raise ValueError(f"novice = {novice!r}; allowed: {', '.join(NOVICE_KEEP)}, or none")
