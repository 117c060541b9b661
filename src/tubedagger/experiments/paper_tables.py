"""The paper's result tables as numbers: (centre, std) per env and column, and which of our algorithms face each.

Columns are the paper's: "LazyDAgger", "EnsembleDAgger", "TubeDAgger".
Its "LazyDAgger" column has two readings (its appendix calls the sweep
"distance expert"; its method text says LazyDAgger with thresholds on the
action distance), so two of our algorithms face it: the `distance` oracle
and `lazy-distance` (LazyDAgger's classifier with (β_H, β_R) = (β+, β−)).

Statistics, as the paper states them or as its numbers force:

| table | where | centre |
|---|---|---|
| REWARD | main text, "Comparison of evaluation rewards" | median (its caption) |
| SWITCHES_MAIN | main text, "The mean number of context switches until the task was solved" | mean (its caption) |
| SWITCHES_APPENDIX | appendix, "The number of context switches until solved" | median ("0.00 ± 7.08" in its sibling table is no mean of counts ≥ 0) |
| EXPERT_ACTIONS_APPENDIX | appendix, "The total number of expert actions until solved" | median; read as the 0-based index of the solving iteration (`loop.metrics`) |

NaN where the paper prints NaN (no solved run, or not run).
"""

from __future__ import annotations

NAN = float("nan")

COLUMNS = ("LazyDAgger", "EnsembleDAgger", "TubeDAgger")
FACING = {"distance": "LazyDAgger", "lazy-distance": "LazyDAgger", "ensemble": "EnsembleDAgger", "tube": "TubeDAgger"}
"""Our algorithm -> the paper's column it is compared with."""


def _table(rows: dict[str, tuple[tuple[float, float], ...]]) -> dict[str, dict[str, tuple[float, float]]]:
    return {env: dict(zip(COLUMNS, cells)) for env, cells in rows.items()}


REWARD = _table({
    "ant": ((8013.46, 103.36), (8065.50, 38.69), (7739.51, 139.28)),
    "halfcheetah": ((10197.03, 403.71), (10789.82, 111.25), (9134.71, 732.20)),
    "inverted_double_pendulum": ((8651.46, 615.54), (8665.62, 503.88), (9359.60, 377.46)),
    "inverted_pendulum": ((1000.0, 0.0), (1000.0, 0.0), (1000.0, 0.0)),
})
SWITCHES_MAIN = _table({
    "ant": ((242.00, 200.98), (219.80, 54.88), (186.50, 34.85)),
    "halfcheetah": ((536.20, 357.23), (109.20, 131.45), (84.00, 4.24)),
    "inverted_double_pendulum": ((2327.20, 1214.42), (0.0, 0.0), (0.0, 0.0)),
    "inverted_pendulum": ((1426.40, 221.35), (283.60, 58.03), (31.60, 14.52)),
})
SWITCHES_APPENDIX = _table({
    "ant": ((171.50, 186.61), (235.00, 27.63), (10.00, 6.16)),
    "halfcheetah": ((316.00, 151.09), (66.00, 34.01), (30.50, 7.20)),
    "humanoid": ((602.00, 19.07), (NAN, NAN), (49.00, 4.87)),
    "humanoidstandup": ((643.00, 125.40), (NAN, NAN), (61.00, 2.55)),
    "inverted_double_pendulum": ((118.00, 186.12), (188.00, 1.58), (0.0, 0.0)),
    "inverted_pendulum": ((94.00, 202.12), (155.00, 22.92), (0.0, 0.0)),
    "pusher": ((NAN, NAN), (323.00, 7.77), (NAN, NAN)),
    "reacher": ((NAN, NAN), (NAN, NAN), (NAN, NAN)),
})
EXPERT_ACTIONS_APPENDIX = _table({
    "ant": ((0.0, 7.08), (1.0, 0.89), (2.0, 1.44)),
    "halfcheetah": ((1.0, 5.58), (0.0, 0.89), (3.5, 4.47)),
    "humanoid": ((1.0, 15.69), (NAN, NAN), (1.0, 0.84)),
    "humanoidstandup": ((0.0, 2.38), (NAN, NAN), (0.0, 0.44)),
    "inverted_double_pendulum": ((1.0, 3.79), (0.0, 0.0), (0.0, 0.0)),
    "inverted_pendulum": ((2.0, 4.12), (1.0, 1.14), (0.0, 0.0)),
    "pusher": ((NAN, NAN), (0.0, 0.0), (NAN, NAN)),
    "reacher": ((NAN, NAN), (NAN, NAN), (NAN, NAN)),
})


def cell(table: dict, env: str, algorithm: str) -> tuple[float, float] | None:
    """(centre, std) of the paper's cell that our `algorithm` faces on `env`; None when there is none."""
    column = FACING.get(algorithm)
    return table.get(env, {}).get(column) if column else None


def text(table: dict, env: str, algorithm: str) -> str:
    """The cell as the paper prints it ("186.5 ± 34.9"), "NaN" where it prints NaN, "–" where it has none."""
    found = cell(table, env, algorithm)
    if found is None:
        return "–"
    centre, std = found
    return "NaN" if centre != centre else f"{centre:.1f} ± {std:.1f}"
