"""The checks every experiment spec shares: a sweep's `SweepConfig` and a host run's `HostRunSpec`.

Both name seeds, registered algorithms, per-algorithm parameters and
options, and a novice to keep; each value is checked here, once, with one
message for each mistake (naming the value and what is allowed), whichever
spec the user wrote. No jax is imported until an algorithm is looked up.
"""

from __future__ import annotations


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


def check_novice(novice) -> None:
    """None, or one of `loop.novice.NOVICE_KEEP` ("best", "final")."""
    from tubedagger.loop.novice import NOVICE_KEEP

    if novice is not None and novice not in NOVICE_KEEP:
        raise ValueError(f"novice = {novice!r}; allowed: {', '.join(NOVICE_KEEP)}, or none")
