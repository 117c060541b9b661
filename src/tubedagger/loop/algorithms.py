"""The algorithm registry: one entry per algorithm, everything a sweep, a report or the CLI needs.

    algo = get_algorithm("tube")
    gate = algo.make_gate({"aligner": ...}, tube=tube)     # static options, validated
    params = algo.params(beta_minus=0.2, beta_plus=0.7)    # traced floats, validated
    config = algo.loop_config(LoopConfig(iterations=10))   # e.g. DAgger labels every visited state

An entry names the gate class; the gate's dataclass fields are the
algorithm's static options and its `Params` type its sweepable parameters
with their defaults. Adding an algorithm is one `register(Algorithm(...))`
call next to its gate (a test defines a toy gate in the test file alone and
runs it in a sweep).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from tubedagger.loop.config import LoopConfig
from tubedagger.loop.gates import (
    BCGate,
    DAggerGate,
    DistanceGate,
    EnsembleGate,
    EnsembleHysteresisGate,
    Gate,
    LazyDistanceGate,
    LazyGate,
    SafeGate,
    TubeGate,
)
from tubedagger.loop.hg import HGGate
from tubedagger.loop.thrifty import ThriftyGate


@dataclasses.dataclass(frozen=True, kw_only=True)
class Algorithm:
    """One registry entry."""

    label: str
    """Display name in reports ("TubeDAgger")."""
    gate: type[Gate]
    """The gate class; built as gate(**options) (plus tube=... when `needs_tube`)."""
    summary: str = ""
    """One line for reports: what the gate compares with what."""
    label_all: bool = False
    """Label every visited state of a collection episode (classic DAgger), not only the supervised ones."""
    needs_tube: bool = False
    """The gate is built from the expert's reach-tube (one cell per tube variant)."""

    @property
    def name(self) -> str:
        """Short name used in sweep files, results and the CLI ("tube"): the gate's own `Gate.name`, stated
        once, on the gate."""
        return self.gate.name

    @property
    def option_names(self) -> tuple[str, ...]:
        """The gate's static options (its dataclass fields, the tube excepted)."""
        return tuple(f.name for f in dataclasses.fields(self.gate) if f.name != "tube")

    @property
    def param_names(self) -> tuple[str, ...]:
        """The gate's traced, sweepable parameters."""
        return self.gate.Params.field_names()

    @property
    def thresholds(self) -> bool:
        """Whether the algorithm takes a (β−, β+) pair (a threshold grid in a sweep)."""
        return {"beta_minus", "beta_plus"} <= set(self.param_names)

    def default_params(self) -> Any:
        return self.gate.Params()

    def params(self, **values) -> Any:
        """The gate's Params with `values` over its defaults; unknown names and bad values raise ValueError."""
        return self.gate.params(**values)

    def check_options(self, options: Mapping[str, Any] | None) -> None:
        """Raise ValueError for an option name the gate does not have, naming the allowed ones."""
        unknown = sorted(set(options or {}) - set(self.option_names))
        if unknown:
            raise ValueError(f"algorithm {self.name!r} has no option {unknown[0]!r}; allowed: "
                             f"{', '.join(self.option_names) or 'none'}")

    def make_gate(self, options: Mapping[str, Any] | None = None, *, tube=None) -> Gate:
        """The gate with these static options (unknown names raise ValueError naming the allowed ones)."""
        self.check_options(options)
        options = dict(options or {})
        for name, value in options.items():  # TOML gives lists where the dataclass wants tuples
            if isinstance(value, list):
                options[name] = tuple(value)
        if self.needs_tube:
            if tube is None:
                raise ValueError(f"algorithm {self.name!r} needs a reach-tube")
            return self.gate(tube=tube, **options)
        return self.gate(**options)

    def loop_config(self, config: LoopConfig) -> LoopConfig:
        """`config` with this algorithm's loop requirements (label_all)."""
        return dataclasses.replace(config, label_all=config.label_all or self.label_all)


ALGORITHMS: dict[str, Algorithm] = {}
"""Every registered algorithm by name, in registration order (the order of reports)."""


def register(algorithm: Algorithm) -> Algorithm:
    """Add an algorithm; a name that is taken raises ValueError."""
    if algorithm.name in ALGORITHMS:
        raise ValueError(f"algorithm {algorithm.name!r} is already registered")
    ALGORITHMS[algorithm.name] = algorithm
    return algorithm


def unregister(name: str) -> None:
    """Remove an algorithm (tests that register toy gates clean up with this)."""
    ALGORITHMS.pop(name, None)


def registry_table() -> str:
    """The gate table of docs/loop.md (Markdown), generated from the registry: name, label, options, params, rule, oracle.

    tests/test_readme.py checks the guide's copy against it; regenerate with
    `python -c "from tubedagger.loop.algorithms import registry_table; print(registry_table())"`.
    """
    def value(v) -> str:
        return f"{v:g}" if isinstance(v, float) else repr(v)

    rows = ["| algorithm | label | gate (static options, defaults) | params (traced, defaults) | rule | oracle |",
            "|---|---|---|---|---|---|"]
    for entry in ALGORITHMS.values():
        options = [f.name if f.name == "tube" else f"{f.name}={value(f.default)}"
                   for f in dataclasses.fields(entry.gate) if f.default is not dataclasses.MISSING or f.name == "tube"]
        defaults = entry.default_params().to_dict()
        params = ", ".join(f"{k} {value(float(v))}" for k, v in defaults.items()) or "none"
        if entry.label_all:
            oracle = "asks every step (labels every visited state)"
        elif entry.needs_tube:
            oracle = "no"
        else:
            oracle = "yes" if entry.gate().oracle else "no"
        cells = [f"`{entry.name}`", entry.label, f"`{entry.gate.__name__}({', '.join(options)})`", params,
                 entry.summary, oracle]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows)


def get_algorithm(name: str) -> Algorithm:
    """The entry of `name`; an unknown name raises ValueError listing the registered ones."""
    if not isinstance(name, str) or name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}")
    return ALGORITHMS[name]


for _entry in (
    Algorithm(label="TubeDAgger", gate=TubeGate, needs_tube=True,
              summary="the state's tube ratio ‖A_t (x - c_t)‖ / r_t against (β−, β+)"),
    Algorithm(label="LazyDAgger", gate=LazyGate,
              summary="a learned doubt classifier (Hoque et al. 2021), hand-back on the measured discrepancy"),
    Algorithm(label="LazyDAgger (β on the action distance)", gate=LazyDistanceGate,
              summary="LazyDAgger's classifier with (β_H, β_R) = (β+, β−) on ‖π̂ - π*‖ (a reading of the paper's "
                      "LazyDAgger sweep)"),
    Algorithm(label="SafeDAgger", gate=SafeGate,
              summary="a learned doubt classifier with one threshold (Zhang & Cho 2017)"),
    Algorithm(label="EnsembleDAgger", gate=EnsembleGate,
              summary="Menda et al. 2019: the novice acts iff its distance to the expert <= τ and the ensemble "
                      "variance <= χ"),
    Algorithm(label="EnsembleDAgger (hysteresis)", gate=EnsembleHysteresisGate,
              summary="the ensemble's spread and distance coupled into one score with (β−, β+) hysteresis"),
    Algorithm(label="LazyDAgger (distance expert)", gate=DistanceGate,
              summary="the true action distance ‖π̂ - π*‖ (an oracle; the paper's LazyDAgger sweep)"),
    Algorithm(label="DAgger", gate=DAggerGate, label_all=True,
              summary="the expert acts with probability β_i, linear decay by default (Ross et al. 2011), every "
                      "visited state labelled"),
    Algorithm(label="HG-DAgger", gate=HGGate,
              summary="Kelly et al. 2019: the expert takes over and hands back itself (a host expert's "
                      "Intervention flag; else a simulated expert: ‖π̂ - π*‖ against (β−, β+)); reports the "
                      "ensemble doubt threshold τ it learns"),
    Algorithm(label="ThriftyDAgger", gate=ThriftyGate,
              summary="Hoque et al. 2021: take over on ensemble novelty or critic risk, thresholds fitted for a "
                      "target intervention rate α_h; hand back on low discrepancy and low risk"),
    Algorithm(label="BC", gate=BCGate, summary="behavioural cloning from the demonstrations alone"),
):
    register(_entry)
