"""The verdict: plain sentences, with numbers, on where TubeDAgger helped in a run and where it did not.

Printed at the end of `tubedagger demo` and written into every report
("What this run shows"). It compares TubeDAgger with each baseline on the
best reward, context switches until solved and expert actions until
solved (means over each algorithm's solved runs), and checks the order of
switch counts against both of the paper's tables where it has them: the
main text's means and the appendix's medians, each counted the paper's way
(`experiments.report`: collections up to its solving index, flag
differences). Ties are ties: an order is never decided by which algorithm
came first. It names a cause only where a number it prints shows it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from tubedagger.experiments import paper_tables

DEGENERATE_PCT = 5.0
"""A gate whose novice acted on less than this % of the collection steps (median over seeds of its highest share
over training) is degenerate: its expert never hands back, so its few switches are not ranked."""


def _degenerate(group: pd.DataFrame) -> bool:
    return float(group["highest_novice_pct"].median()) < DEGENERATE_PCT


ALPHA = 0.05
"""A difference in switches or expert actions is claimed ("fewer", "more") only when a two-sided Mann-Whitney U
test over the two gates' solved runs gives p < ALPHA. Seed-to-seed variation, and the machine-to-machine
variation of XLA's CPU code (it differs with the CPU's instruction set, and RL runs amplify it), must not flip
a claim: a difference inside the seeds' spread reads "no clear difference"."""


def _compare(tube: pd.DataFrame, other: pd.DataFrame, column: str) -> tuple[str, str]:
    """("fewer" | "more" | "same", "p 0.008") for TubeDAgger's solved runs against another's."""
    from scipy.stats import mannwhitneyu

    ours = tube.loc[tube["run/solved"] > 0, column].to_numpy(float)
    theirs = other.loc[other["run/solved"] > 0, column].to_numpy(float)
    if np.unique(np.concatenate([ours, theirs])).size == 1:
        return "same", "equal"
    test = mannwhitneyu(ours, theirs, alternative="two-sided")
    p = float(test.pvalue)
    if not p < ALPHA:
        return "same", f"p {p:.2g}, within the seeds' spread"
    fewer = test.statistic < ours.size * theirs.size / 2  # U of ours below its null mean: ours tend smaller
    return ("fewer" if fewer else "more"), f"p {p:.2g}"


def _judged(word: str, test: str) -> str:
    """'TubeDAgger fewer, p 0.008' / 'no clear difference: p 0.25, within the seeds' spread'."""
    return f"TubeDAgger {word}, {test}" if word in ("fewer", "more") else f"no clear difference: {test}"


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
        switches_word = _compare(tube, other, "run/switches_until_solved")
        actions_word = _compare(tube, other, "run/expert_actions_until_solved")
        words = [f"context switches {t_switch:.1f} vs {switch:.1f} ({_judged(*switches_word)})",
                 f"expert actions {t_actions:.0f} vs {actions:.0f} ({_judged(*actions_word)})",
                 f"best reward {t_reward:.1f} vs {reward:.1f}"]
        lines.append(f"  vs {name}: " + ", ".join(words) + ".")
        (fewer_switches if switches_word[0] == "fewer" else []).append(name)
        (more_actions if actions_word[0] == "more" else []).append((name, actions, switch))
    share = float(tube["highest_novice_pct"].median())
    others = part[~part["algorithm"].isin(["tube", "bc"])]
    other_share = float(others["highest_novice_pct"].median()) if len(others) else float("nan")
    if fewer_switches:
        lines.append(f"  Where it helps: fewer hand-overs to the expert than {', '.join(fewer_switches)}, with the "
                     f"novice acting on up to {share:.0f}% of the collection steps (median of the highest share "
                     f"over training; the baselines: {other_share:.0f}%).")
    if fewer_switches and share < 50:
        lines.append("  Read with care: with the novice acting on under half of the steps, few hand-overs mean "
                     "long take-overs; `tubedagger tube diagnose` measures whether the noisy expert itself leaves "
                     "the tube (a false alarm) before a cause is named.")
    if more_actions:
        lines.append("  Where it does not: more expert actions than " + ", ".join(
            f"{name} ({t_actions:.0f} vs {a:.0f}: {t_switch:.1f} hand-overs of {_per_take_over(t_actions, t_switch)} "
            f"expert actions each vs {sw:.1f} of {_per_take_over(a, sw)})" for name, a, sw in more_actions) + ".")
    this_tube = pd.concat([part[part["algorithm"] != "tube"], tube])  # this tube variant only
    for table, statistic in ((paper_tables.SWITCHES_MAIN, "mean"), (paper_tables.SWITCHES_APPENDIX, "median")):
        if env in table:
            lines.append(_paper_check(env, this_tube, table, statistic))
    return lines


def _per_take_over(actions: float, switches: float) -> str:
    return f"{actions / switches:.0f}" if switches > 0 else "all"


PAPER_SWITCHES = "run/paper_switches_until_solved_flag_diff"
"""The run total that faces the paper's switch counts (the paper's order and counting, `experiments.report`)."""


def _dense_ranks(values: dict[str, float]) -> dict[str, int]:
    """Rank 0 for the smallest value; equal values share a rank, so a tie is never broken by order."""
    distinct = sorted(set(values.values()))
    return {name: distinct.index(value) for name, value in values.items()}


def _paper_check(env: str, part: pd.DataFrame, table: dict, statistic: str) -> str:
    """One sentence: does this run's order of switch counts (paper's counting, `statistic` over solved runs)
    agree with the paper's table on whether TubeDAgger switches least, and on the whole order?"""
    column = PAPER_SWITCHES if PAPER_SWITCHES in part else "run/switches_until_solved"
    ours, paper = {}, {}
    for algorithm in dict.fromkeys(part["algorithm"]):
        found = paper_tables.cell(table, env, algorithm)
        solved = part[(part["algorithm"] == algorithm) & (part["run/solved"] > 0)]
        if found is None or np.isnan(found[0]) or solved.empty:
            continue
        ours[algorithm] = float(getattr(solved[column], statistic)())
        paper[algorithm] = found[0]
    where = "main text" if table is paper_tables.SWITCHES_MAIN else "appendix"
    if len(ours) < 2 or "tube" not in ours:
        return (f"  Paper ({env}, {where}): comparing its switch counts needs TubeDAgger and a baseline that both "
                "solved.")
    our_rank, paper_rank = _dense_ranks(ours), _dense_ranks(paper)
    shown = ", ".join(f"{a} {paper[a]:g}" for a in sorted(paper, key=paper.get))
    measured = ", ".join(f"{a} {ours[a]:.1f}" for a in sorted(ours, key=ours.get))
    least = "switches least" if sum(r == 0 for r in our_rank.values()) == 1 else "switches least (tied)"
    if (our_rank["tube"] == 0) == (paper_rank["tube"] == 0):
        fewest = f"agrees with the paper on whether TubeDAgger {least}"
        order = "and on the whole order" if our_rank == paper_rank else "but not on the whole order"
    else:
        fewest = "DISAGREES with the paper on whether TubeDAgger switches least"
        order = "so on the whole order too"
    counted = "counted the paper's way" if column == PAPER_SWITCHES else "counted our way (an older store)"
    return (f"  Paper ({env}, {where}, {statistic} switches until solved; its LazyDAgger column faced by "
            f"the distance oracle and LazyDAgger on the action distance: {shown}): this run ({measured}; "
            f"{counted}) {fewest}, {order}. The counts themselves are not comparable (other budgets, experts "
            "and tubes).")
