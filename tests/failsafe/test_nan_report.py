"""A run whose metrics went NaN: the report survives it (a whole group NaN, a whole algorithm NaN), never
picks it as the best setting, and says which runs went NaN, one line each."""

import numpy as np
import pandas as pd

from tubedagger.cli import main
from tubedagger.experiments import ResultsStore
from tubedagger.experiments.report import best_thresholds, final_rows, nan_runs

NAN = float("nan")


def cell(algorithm, low, high, seed, rewards, nonfinite_obs=0):
    n = len(rewards)
    setting = f"({low:g}, {high:g})" if algorithm == "tube" else ""
    label = f"{algorithm}" + (f"_b{low:g}-{high:g}" if algorithm == "tube" else "") + f"_seed{seed}"
    went_nan = bool(nonfinite_obs) or not np.all(np.isfinite(rewards))
    return pd.DataFrame({
        "sweep": "t", "env": "nav2d", "algorithm": algorithm, "variant": "obs" if algorithm == "tube" else "",
        "beta_minus": low, "beta_plus": high, "thresholds_swept": algorithm == "tube", "setting": setting,
        "seed": seed, "cell_id": label, "label": label, "iteration": np.arange(n), "eval/reward": rewards,
        "collect/reward": rewards, "collect/novice_fraction": np.linspace(0.5, 1, n), "collect/switches": 1.0,
        "collect/nonfinite_obs": [nonfinite_obs] * n, "collect/nonfinite_scores": [nonfinite_obs] * n,
        "collect/nonfinite_actions": 0, "run/nonfinite": float(went_nan), "run/solved": 0.0,
        "run/solved_iteration": -1.0, "run/switches_until_solved": -1.0, "run/expert_actions_until_solved": -1.0,
        "run/final_novice_fraction": 1.0,
    })


def make_store(root):
    store = ResultsStore(root, create=True)
    parts = [
        cell("tube", 0.5, 0.8, 0, [50.0, 150.0, 190.0]),
        cell("tube", 0.5, 0.8, 1, [60.0, 185.0, 180.0]),
        # a whole group NaN: its rewards went NaN after non-finite observations
        cell("tube", 0.2, 0.7, 0, [NAN, NAN, NAN], nonfinite_obs=7),
        cell("tube", 0.2, 0.7, 1, [NAN, NAN, NAN], nonfinite_obs=3),
        # a whole algorithm NaN (one group, every seed)
        cell("dagger", NAN, NAN, 0, [NAN, NAN, NAN]),
        cell("dagger", NAN, NAN, 1, [NAN, NAN, NAN]),
        cell("bc", NAN, NAN, 0, [10.0, 20.0, 30.0]),
    ]
    for part in parts:
        store.write(part["cell_id"][0], part)
    return store


def test_the_best_setting_never_is_a_nan_group(tmp_path):
    runs = final_rows(make_store(tmp_path / "run").read())
    best = best_thresholds(runs)
    assert set(best.loc[best["algorithm"] == "tube", "setting"]) == {"(0.5, 0.8)"}
    assert set(best["algorithm"]) == {"tube", "dagger", "bc"}  # the all-NaN algorithm is still reported


def test_nan_runs_are_named_one_line_each(tmp_path):
    lines = nan_runs(make_store(tmp_path / "run").read())
    assert [line.split(" ")[0] for line in lines] == ["dagger_seed0", "dagger_seed1", "tube_b0.2-0.7_seed0",
                                                       "tube_b0.2-0.7_seed1"]
    assert "21 collect/nonfinite_obs" in lines[2] and "eval reward NaN in iterations 0, 1, 2" in lines[2]
    assert "setting (0.2, 0.7), seed 0" in lines[2]


def test_report_survives_a_group_that_is_nan_and_says_which_runs(tmp_path, capsys):
    make_store(tmp_path / "run")
    assert main(["report", str(tmp_path / "run")]) == 0
    report = (tmp_path / "run" / "report" / "report.md").read_text()
    section = report.split("## Runs that went NaN")[1].split("##")[0]
    named = [line for line in section.splitlines() if line.startswith("- ")]
    assert len(named) == 4 and all(("dagger_seed" in l) or ("tube_b0.2-0.7" in l) for l in named)
    assert "bc_seed0" not in section and "tube_b0.5-0.8" not in section


def test_a_clean_store_says_none_went_nan(tmp_path):
    store = ResultsStore(tmp_path / "run", create=True)
    store.write("bc_seed0", cell("bc", NAN, NAN, 0, [10.0, 20.0, 30.0]))
    assert main(["report", str(tmp_path / "run")]) == 0
    assert "None: every observation" in (tmp_path / "run" / "report" / "report.md").read_text()
