"""The verdict's sentences: a degenerate gate is flagged, not ranked; otherwise each baseline is compared."""

import pandas as pd

from tubedagger.experiments.verdict import verdict


def _runs(tube_pct: float, lazy_pct: float = 90.0) -> pd.DataFrame:
    rows = []
    for algorithm, entry, switches, actions, pct in (("tube", "TubeDAgger (obs)", 3.0, 900.0, tube_pct),
                                                     ("lazy", "LazyDAgger", 10.0, 200.0, lazy_pct)):
        for seed in range(3):
            rows.append({"env": "inverted_pendulum", "algorithm": algorithm, "entry": entry,
                         "variant": "obs" if algorithm == "tube" else "", "run/solved": 1.0,
                         "run/switches_until_solved": switches, "run/expert_actions_until_solved": actions,
                         "best_eval_reward": 1000.0, "highest_novice_pct": pct})
    return pd.DataFrame(rows)


def test_a_gate_whose_novice_hardly_acts_is_flagged_not_ranked():
    lines = verdict(_runs(tube_pct=1.0))
    text = "\n".join(lines)
    assert "Degenerate gate: TubeDAgger's novice acted on at most 1.0%" in text
    assert "fewer context switches" not in text and "Where it helps" not in text


def test_a_working_gate_is_compared_with_each_baseline():
    text = "\n".join(verdict(_runs(tube_pct=80.0)))
    assert "vs LazyDAgger: TubeDAgger needed fewer context switches (3.0 vs 10.0), more expert actions (900 vs 200)" \
        in text
    assert "Degenerate" not in text


def test_a_degenerate_baseline_is_not_ranked():
    text = "\n".join(verdict(_runs(tube_pct=80.0, lazy_pct=2.0)))
    assert "vs LazyDAgger: a degenerate gate" in text and "fewer context switches" not in text
