"""The report's expert-call table adds the expert's seconds where every run has them (host runs)."""

import numpy as np
import pandas as pd

from tubedagger.experiments.expert_calls import cost_table


def runs(**extra):
    return pd.DataFrame({"env": "toy", "entry": "TubeDAgger", "run/solved": [1.0, 0.0], "run/demo_queries": 30.0,
                         "run/expert_queries": [40.0, 60.0], "run/expert_queries_until_solved": [20.0, -1.0],
                         "tube/expert_calls": 2400.0, **extra})


def test_seconds_columns_appear_only_where_every_run_has_them():
    caption, header, body = cost_table(runs(), ["TubeDAgger"])
    assert header[-1] == "total, whole run" and "seconds" not in caption
    caption, header, body = cost_table(runs(**{"run/expert_seconds": [12.0, 20.0],
                                              "run/expert_seconds_until_solved": [7.5, -1.0]}), ["TubeDAgger"])
    assert header[-2:] == ["expert seconds until solved", "expert seconds, whole run"]
    assert body[0][-2:] == ["7.5", "16.0"] and "seconds of attention" in caption
    mixed = runs(**{"run/expert_seconds": [12.0, np.nan], "run/expert_seconds_until_solved": [7.5, np.nan]})
    assert cost_table(mixed, ["TubeDAgger"])[1][-1] == "total, whole run"  # a sweep's runs among them: left out
