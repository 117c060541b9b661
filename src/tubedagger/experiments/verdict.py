"""The verdict: plain sentences, with numbers, on where TubeDAgger helped in a run and where it did not.

Printed at the end of `tubedagger demo` and written into every report
("What this run shows"). It compares TubeDAgger with each baseline on the
best reward, context switches until solved and expert actions until
solved (means over each algorithm's solved runs), and checks the order of
switch counts against the paper's main-text table where the paper has one.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

PAPER_SWITCHES_UNTIL_SOLVED = {
    # Table "The mean number of context switches until the task was solved" (tab:burden):
    # its LazyDAgger column is the action-distance sweep, our `distance`.
    "inverted_pendulum": {"tube": 31.6, "distance": 1426.4, "ensemble": 283.6},
    "inverted_double_pendulum": {"tube": 0.0, "distance": 2327.2, "ensemble": 0.0},
    "halfcheetah": {"tube": 84.0, "distance": 536.2, "ensemble": 109.2},
    "ant": {"tube": 186.5, "distance": 242.0, "ensemble": 219.8},
}
"""The paper's main-text switches until solved, per env and (our) algorithm name."""
DEGENERATE_PCT = 5.0
"""A gate whose novice acted on less than this % of the collection steps (median over seeds of its highest share
over training) is degenerate: its expert never hands back, so its few switches are not ranked."""


def _degenerate(group: pd.DataFrame) -> bool:
    return float(group["highest_novice_pct"].median()) < DEGENERATE_PCT



def _mean(group: pd.DataFrame, column: str) -> tuple[float, int]:
    solved = group[group["run/solved"] > 0]
    return (float(solved[column].mean()) if len(solved) else float("nan")), len(solved)


def verdict(runs: pd.DataFrame) -> list[str]:
    """Plain sentences, with numbers, on how TubeDAgger compares with each baseline (and with the paper).

    `runs` are the report's best-setting runs (`report.best_thresholds(report.final_rows(rows))`).
    Until-solved counts are means over the solved runs of each algorithm.
    """
    lines = []
    for env in sorted(runs["env"].unique()):
        part = runs[runs["env"] == env]
        tube = part[part["algorithm"] == "tube"]
        if tube.empty:
            continue
        for variant in sorted(tube["variant"].unique()):
            lines += _env_verdict(env, part, tube[tube["variant"] == variant])
    return lines


def _env_verdict(env: str, part: pd.DataFrame, tube: pd.DataFrame) -> list[str]:
    entry = tube["entry"].iloc[0]
    t_switch, t_solved = _mean(tube, "run/switches_until_solved")
    t_actions, _ = _mean(tube, "run/expert_actions_until_solved")
    t_reward = float(tube["best_eval_reward"].median())
    if t_solved == 0:
        lines = [f"{env}: {entry} solved none of its {len(tube)} runs within the budget (best reward {t_reward:.1f}, "
                 "median): no until-solved comparison."]
    else:
        lines = [f"{env}: {entry} solved {t_solved}/{len(tube)} runs, best reward {t_reward:.1f} (median), "
                 f"{t_switch:.1f} context switches and {t_actions:.0f} expert actions until solved "
                 "(means over solved runs)."]
    from tubedagger.loop import ALGORITHMS

    if _degenerate(tube):
        lines.append(f"  Degenerate gate: TubeDAgger's novice acted on at most "
                     f"{float(tube['highest_novice_pct'].median()):.1f}% of the collection steps (median over seeds): "
                     "its expert (almost) never handed back, so its switch count is not ranked. The tube does not "
                     "hold the states the noisy expert visits (`tubedagger tube diagnose` says what to change).")
        return lines
    fewer_switches, more_actions = [], []
    order = list(ALGORITHMS)
    for algorithm in sorted(dict.fromkeys(part["algorithm"]), key=lambda a: order.index(a) if a in order else 99):
        if algorithm in ("tube", "bc"):
            continue
        other = part[part["algorithm"] == algorithm]
        name = other["entry"].iloc[0]
        switch, solved = _mean(other, "run/switches_until_solved")
        actions, _ = _mean(other, "run/expert_actions_until_solved")
        reward = float(other["best_eval_reward"].median())
        if _degenerate(other):
            lines.append(f"  vs {name}: a degenerate gate (its novice acted on at most "
                         f"{float(other['highest_novice_pct'].median()):.1f}% of the collection steps): not ranked.")
            continue
        if solved == 0 or t_solved == 0:
            lines.append(f"  vs {name}: best reward {t_reward:.1f} vs {reward:.1f}; "
                         f"{'TubeDAgger' if t_solved == 0 else name} never solved, so no until-solved comparison.")
            continue
        words = [("fewer" if t_switch < switch else "more" if t_switch > switch else "as many") +
                 f" context switches ({t_switch:.1f} vs {switch:.1f})",
                 ("fewer" if t_actions < actions else "more" if t_actions > actions else "as many") +
                 f" expert actions ({t_actions:.0f} vs {actions:.0f})",
                 f"best reward {t_reward:.1f} vs {reward:.1f}"]
        lines.append(f"  vs {name}: TubeDAgger needed " + ", ".join(words) + ".")
        (fewer_switches if t_switch < switch else []).append(name)
        (more_actions if t_actions > actions else []).append(name)
    share = float(tube["highest_novice_pct"].median())
    others = part[~part["algorithm"].isin(["tube", "bc"])]
    other_share = float(others["highest_novice_pct"].median()) if len(others) else float("nan")
    if fewer_switches and share < 50:
        lines.append(f"  Read with care: TubeDAgger's novice acted on at most {share:.0f}% of the collection steps "
                     f"(median of the highest share over training; the baselines: {other_share:.0f}%). Its few "
                     "hand-overs come from an expert that seldom hands back: the noisy expert's states (σ on its "
                     "actions) rarely fall back below β− in this tube (`tubedagger tube diagnose` measures it).")
    elif fewer_switches:
        lines.append(f"  Where it helps: fewer hand-overs to the expert than {', '.join(fewer_switches)}, with the "
                     f"novice acting on up to {share:.0f}% of the collection steps: the tube keeps the expert away "
                     "while the state stays near the expert's own trajectories.")
    if more_actions:
        lines.append(f"  Where it does not: more expert actions than {', '.join(more_actions)}: each take-over "
                     "lasts until the state is back deep inside the tube (below β−), so the expert acts for long "
                     "stretches.")
    paper = PAPER_SWITCHES_UNTIL_SOLVED.get(env)
    if paper:
        lines.append(_paper_check(env, part, paper, t_switch))
    return lines


def _paper_check(env: str, part: pd.DataFrame, paper: dict, t_switch: float) -> str:
    ours = {}
    for algorithm in paper:
        group = part[part["algorithm"] == algorithm]
        if not group.empty:
            ours[algorithm] = _mean(group, "run/switches_until_solved")[0]
    ours = {a: v for a, v in ours.items() if np.isfinite(v)}
    if len(ours) < 2 or "tube" not in ours:
        return f"  Paper ({env}): comparing its switch counts needs TubeDAgger and a baseline that both solved."
    paper_order = sorted(ours, key=lambda a: paper[a])
    our_order = sorted(ours, key=lambda a: ours[a])
    shown = ", ".join(f"{a} {paper[a]:g}" for a in paper_order)
    measured = ", ".join(f"{a} {ours[a]:.1f}" for a in our_order)
    fewest = "agrees" if our_order[0] == paper_order[0] == "tube" else "DISAGREES"
    order = "and on the whole order" if paper_order == our_order else "but not on the order of the others"
    return (f"  Paper ({env}, mean switches until solved, its LazyDAgger column = our distance oracle: {shown}): "
            f"this run ({measured}) {fewest} that TubeDAgger switches least, {order}; the counts themselves "
            "are not comparable (other budgets, experts and tubes).")
