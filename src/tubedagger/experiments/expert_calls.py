"""What each run cost the expert, from the results store: demonstrations + tube + loop.

The paper's measures (switches and expert actions until solved) leave out
two costs a user pays as well: the demonstrations that seed the dataset and
the rollouts the tube was built from. Every one of them is an expert call
(one per live env step), counted where it happens:

| part | column of a run's rows | counted by |
|---|---|---|
| demonstrations | run/demo_queries | both drivers (`loop.metrics`; 0 for recorded demonstrations) |
| tube | tube/expert_calls | the tube's metadata `expert_calls` (`tube.gotube`, `tube.recorded`) |
| loop until solved | run/expert_queries_until_solved | the collections before the solving iteration |
| loop, whole run | run/expert_queries | every active iteration's collection |

Attribution of the tube: it is built once and every cell of a sweep that
uses it shares it. A user who runs one algorithm pays it once, so each
algorithm that needs a tube carries its whole cost (not a share per cell).
Algorithms without a tube carry 0.

Runs of stores written before these counts existed lack the columns; the
table is then left out.

Host runs also record the expert's wall-clock seconds (`run/expert_seconds`:
the demonstrations and every collection; `run/expert_seconds_until_solved`;
for a person at the teleop page, their seconds of attention, take-over to
hand-back): the table adds them as two columns where every run has them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

DEMOS, TUBE, LOOP_UNTIL_SOLVED, LOOP = ("run/demo_queries", "tube/expert_calls", "run/expert_queries_until_solved",
                                        "run/expert_queries")
SECONDS, SECONDS_UNTIL_SOLVED = "run/expert_seconds", "run/expert_seconds_until_solved"


def has_counts(runs: pd.DataFrame) -> bool:
    """The store's runs carry the demonstrations' and the whole loop's counts."""
    return DEMOS in runs and LOOP in runs


def with_totals(runs: pd.DataFrame) -> pd.DataFrame:
    """`runs` (one row per run) plus `calls/demos`, `calls/tube`, `calls/total_until_solved` (NaN where the run
    did not solve) and `calls/total` (demonstrations + tube + the whole run's loop)."""
    out = runs.copy()
    tube = out[TUBE].fillna(0.0) if TUBE in out else pd.Series(0.0, index=out.index)
    out["calls/demos"] = out[DEMOS].astype(float)
    out["calls/tube"] = tube.astype(float)
    solved = out["run/solved"] > 0
    out["calls/total_until_solved"] = np.where(solved, out["calls/demos"] + tube + out[LOOP_UNTIL_SOLVED], np.nan)
    out["calls/total"] = out["calls/demos"] + tube + out[LOOP].astype(float)
    return out


def _count(value: float) -> str:
    return f"{value:,.0f}" if np.isfinite(value) else "–"


def cost_table(best: pd.DataFrame, entry_order: list[str]) -> tuple[str, list[str], list[list[str]]] | None:
    """(caption, header, body) of the expert-call table at each algorithm's best setting; None for old stores."""
    if not has_counts(best):
        return None
    runs = with_totals(best)
    header = ["env", "algorithm", "demos", "tube (once)", "loop until solved", "loop, whole run",
              "total until solved", "total, whole run"]
    seconds = SECONDS in runs and SECONDS_UNTIL_SOLVED in runs and runs[SECONDS].notna().all()
    if seconds:
        header += ["expert seconds until solved", "expert seconds, whole run"]
    body = []
    for env in sorted(runs["env"].unique()):
        for entry in entry_order:
            group = runs[(runs["env"] == env) & (runs["entry"] == entry)]
            if group.empty:
                continue
            solved = group[group["run/solved"] > 0]
            tube = group["calls/tube"].max()
            body.append([env, entry, _count(group["calls/demos"].mean()), _count(tube) if tube > 0 else "0",
                         _count(solved[LOOP_UNTIL_SOLVED].mean()) if len(solved) else "not solved",
                         _count(group[LOOP].mean()),
                         _count(solved["calls/total_until_solved"].mean()) if len(solved) else "not solved",
                         _count(group["calls/total"].mean())])
            if seconds:
                body[-1] += [f"{solved[SECONDS_UNTIL_SOLVED].mean():.1f}" if len(solved) else "not solved",
                             f"{group[SECONDS].mean():.1f}"]
    caption = ("Expert calls (one per live env step the expert was asked), at the best setting: the demonstrations, "
               "the tube's rollouts (built once; each algorithm that uses it carries its whole cost, as a user who "
               "runs it alone pays it), the loop's queries until solved (mean over solved runs) and over the whole "
               "run (mean over runs), and their totals. The paper's measures leave out the demonstrations and the "
               "tube." + (" Expert seconds: the expert's wall-clock seconds (a person's seconds of attention at the "
                          "teleop page), demonstrations included." if seconds else ""))
    return caption, header, body


def total_until_solved_cell(group: pd.DataFrame) -> str:
    """The summary table's cell: mean total expert calls until solved over the solved runs, or "not solved"."""
    if not has_counts(group):
        return "–"
    solved = with_totals(group)
    solved = solved[solved["run/solved"] > 0]
    return _count(solved["calls/total_until_solved"].mean()) if len(solved) else "not solved"


__all__ = ["cost_table", "has_counts", "total_until_solved_cell", "with_totals"]
