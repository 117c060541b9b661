"""The verdict's sentences: a degenerate gate is flagged, not ranked; otherwise each baseline is compared."""

import pandas as pd

from tubedagger.experiments.verdict import verdict


def _runs(tube_pct: float, lazy_pct: float = 90.0, env: str = "inverted_pendulum",
          gates=(("tube", "TubeDAgger (obs)", 3.0, 900.0), ("lazy", "LazyDAgger", 10.0, 200.0)),
          paper_switches: dict | None = None) -> pd.DataFrame:
    """5 solved seeds per gate, values spread by ±1 around the given means; `paper_switches`: algorithm ->
    per-seed paper-counted switches (default: ours)."""
    rows = []
    for algorithm, entry, switches, actions in gates:
        pct = tube_pct if algorithm == "tube" else lazy_pct
        for seed, offset in enumerate((-1.0, -0.5, 0.0, 0.5, 1.0)):
            paper = (paper_switches or {}).get(algorithm, (switches,) * 5)[seed]
            rows.append({"env": env, "algorithm": algorithm, "entry": entry,
                         "variant": "obs" if algorithm == "tube" else "", "run/solved": 1.0,
                         "run/switches_until_solved": max(switches + offset, 0.0),
                         "run/expert_actions_until_solved": actions + offset,
                         "run/paper_switches_until_solved_flag_diff": paper,
                         "best_eval_reward": 1000.0, "highest_novice_pct": pct})
    return pd.DataFrame(rows)


def test_a_gate_whose_novice_hardly_acts_is_flagged_not_ranked():
    lines = verdict(_runs(tube_pct=1.0))
    text = "\n".join(lines)
    assert "Degenerate gate: TubeDAgger's novice acted on at most 1.0%" in text
    assert "TubeDAgger fewer" not in text and "Where it helps" not in text


def test_a_working_gate_is_compared_with_each_baseline():
    text = "\n".join(verdict(_runs(tube_pct=80.0)))
    assert ("vs LazyDAgger: context switches 3.0 vs 10.0 (TubeDAgger fewer, p 0.0079), expert actions 900 vs 200 "
            "(TubeDAgger more, p 0.0079)") in text
    assert "Degenerate" not in text


def test_a_degenerate_baseline_is_not_ranked():
    text = "\n".join(verdict(_runs(tube_pct=80.0, lazy_pct=2.0)))
    assert "vs LazyDAgger: a degenerate gate" in text and "TubeDAgger fewer" not in text


def test_more_expert_actions_are_shown_per_hand_over_not_explained():
    text = "\n".join(verdict(_runs(tube_pct=80.0)))
    assert ("Where it does not: more expert actions than LazyDAgger (900 vs 200: 3.0 hand-overs of 300 expert actions "
            "each vs 10.0 of 20)") in text
    assert "deep inside the tube" not in text  # a cause no printed number shows


def test_both_paper_tables_are_checked_and_a_tie_stays_a_tie():
    # inverted_double_pendulum: the paper has TubeDAgger 0 and EnsembleDAgger 0 (main) / 188 (appendix).
    gates = (("tube", "TubeDAgger (obs)", 0.0, 50.0), ("ensemble", "EnsembleDAgger", 0.0, 50.0),
             ("distance", "LazyDAgger (distance expert)", 9.0, 50.0))
    text = "\n".join(verdict(_runs(tube_pct=90.0, env="inverted_double_pendulum", gates=gates,
                                   paper_switches={"ensemble": (0.0, 0.0, 0.0, 300.0, 400.0)})))
    main = [line for line in text.splitlines() if "main text, mean" in line][0]
    appendix = [line for line in text.splitlines() if "appendix, median" in line][0]
    # Main text: ours tube 0.3, ensemble 140 (mean), distance 9; the paper tube 0 = ensemble 0 < distance.
    assert "agrees with the paper on whether TubeDAgger switches least, but not on the whole order" in main
    # Appendix: ours tube 0 = ensemble 0 (median) < distance 9; the paper tube 0 < distance 118 < ensemble 188.
    assert "agrees with the paper on whether TubeDAgger switches least (tied), but not on the whole order" in appendix
    assert "counted the paper's way" in main


def test_the_paper_order_agrees_only_when_the_ranks_do():
    gates = (("tube", "TubeDAgger (obs)", 5.0, 50.0), ("ensemble", "EnsembleDAgger", 50.0, 50.0),
             ("distance", "LazyDAgger (distance expert)", 500.0, 50.0))
    text = "\n".join(verdict(_runs(tube_pct=90.0, gates=gates)))  # the paper: tube 31.6 < ensemble < distance
    assert "inverted_pendulum, main text, mean switches until solved" in text
    assert "agrees with the paper on whether TubeDAgger switches least, and on the whole order" in text
    flipped = (("tube", "TubeDAgger (obs)", 60.0, 50.0),) + gates[1:]
    assert "DISAGREES with the paper on whether TubeDAgger switches least, so on the whole order too" in "\n".join(
        verdict(_runs(tube_pct=90.0, gates=flipped)))


def test_a_difference_inside_the_seeds_spread_is_not_claimed():
    # Overlapping seeds: tube 9..11 switches, LazyDAgger 9.5..11.5: no rank test would call that a difference.
    gates = (("tube", "TubeDAgger (obs)", 10.0, 200.0), ("lazy", "LazyDAgger", 10.5, 200.0))
    text = "\n".join(verdict(_runs(tube_pct=80.0, gates=gates)))
    assert "context switches 10.0 vs 10.5 (no clear difference: p 0.4" in text
    assert "expert actions 200 vs 200 (no clear difference: p 1" in text
    assert "Where it helps" not in text and "Where it does not" not in text
