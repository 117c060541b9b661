"""Aligners from a sweep file and the command line: canonical, part of the cell identity, bad input named."""

import json
import textwrap

import pytest

from tubedagger.experiments import SweepConfig, TubeSettings, load_results, plan, run_sweep
from tubedagger.experiments.config import load_sweep_config, sweep_from_dict, with_aligner
from tubedagger.tube.align import parse_aligner

BASE = {"name": "align", "env": "nav2d", "seeds": [0], "algorithms": ["tube"],
        "thresholds": {"tube": [[0.5, 1.0]]}}


def ids(config):
    return [c.cell_id for c in plan(config, "hash")]


def test_the_aligner_is_canonical_and_part_of_the_cell_identity():
    default = sweep_from_dict(BASE)
    step = sweep_from_dict({**BASE, "options": {"tube": {"aligner": "step"}}})
    window = sweep_from_dict({**BASE, "options": {"tube": {"aligner": "window"}}})
    spelled = sweep_from_dict({**BASE, "options": {"tube": {"aligner": {"name": "window", "w": 8}}}})
    other = sweep_from_dict({**BASE, "options": {"tube": {"aligner": {"name": "window", "w": 3}}}})
    assert window.options["tube"]["aligner"] == {"name": "window", "w": 8, "slack": 0.0, "max_lag": None}
    assert ids(step) == ids(default)  # naming the default changes nothing
    assert ids(window) == ids(spelled)
    assert len({ids(default)[0], ids(window)[0], ids(other)[0]}) == 3


def test_a_toml_sweep_names_its_aligner(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(textwrap.dedent("""
        name = "align"
        env = "nav2d"
        algorithms = ["tube"]
        [options.tube]
        aligner = { name = "filter", w = 3, band = 10 }
    """))
    config = load_sweep_config(path)
    assert config.options["tube"]["aligner"] == {"name": "filter", "w": 3, "band": 10, "speed_std": 1.0,
                                                 "sharpness": 6.0}
    assert json.loads(json.dumps(config.to_dict()))["options"]["tube"]["aligner"]["name"] == "filter"


@pytest.mark.parametrize("aligner, message", [
    ("dtw", "options.tube.aligner: unknown aligner 'dtw'; allowed: step, window, filter"),
    ({"name": "window", "w": 0}, "options.tube.aligner: aligner 'window': w = 0; allowed: an int >= 1"),
    ({"name": "window", "band": 3}, "aligner 'window' has no parameter 'band'; allowed: w, slack, max_lag"),
])
def test_bad_aligners_in_a_sweep_are_refused_up_front(aligner, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        sweep_from_dict({**BASE, "options": {"tube": {"aligner": aligner}}})


def test_command_line_spelling():
    assert parse_aligner("window:w=4,slack=0.1") == {"name": "window", "w": 4, "slack": 0.1, "max_lag": None}
    assert parse_aligner("step") == {"name": "step"}
    for text, message in (("window:w", "'w' is not name=value"), ("window:w=x", "w = 'x'; allowed: a number"),
                          ("window:w=0", "w = 0; allowed: an int >= 1"), ("nope", "unknown aligner 'nope'")):
        with pytest.raises(ValueError, match=message):
            parse_aligner(text)
    config = with_aligner(sweep_from_dict(BASE), "window:w=4")
    assert config.options["tube"]["aligner"] == {"name": "window", "w": 4, "slack": 0.0, "max_lag": None}
    with pytest.raises(ValueError, match="no algorithm of the sweep \\(distance\\) has an aligner option"):
        with_aligner(sweep_from_dict({**BASE, "algorithms": ["distance"], "thresholds": {}}), "window")


def test_cli_sweep_refuses_a_bad_aligner_before_any_work(tmp_path, capsys):
    from tubedagger.cli import main

    out = tmp_path / "run"
    assert main(["sweep", "nav2d", str(out), "--aligner", "window:w=0"]) == 2
    assert "w = 0; allowed: an int >= 1" in capsys.readouterr().err
    assert not out.exists()


def test_the_registry_builds_the_gate_from_the_canonical_table():
    import numpy as np

    from tubedagger.loop import get_algorithm
    from tubedagger.tube.align import WindowAligner
    from tubedagger.tube.tube import ball_tube

    options = sweep_from_dict({**BASE, "options": {"tube": {"aligner": {"name": "window", "w": 3}}}}).options["tube"]
    gate = get_algorithm("tube").make_gate(options, tube=ball_tube(np.arange(3), np.zeros((3, 4)), 1.0))
    assert gate.aligner == WindowAligner(w=3)


@pytest.mark.slow
def test_a_sweep_runs_with_the_window_aligner(tmp_path):
    config = SweepConfig(name="align", env="nav2d", seeds=(0,), algorithms=("tube",),
                         thresholds={"tube": ((0.5, 1.0),)}, options={"tube": {"aligner": "window"}},
                         tube=TubeSettings(bound="order", batch_size=64),
                         loop={"iterations": 1, "eval_episodes": 1, "train_steps": 10, "expert_episodes": 1})
    run_sweep(config, tmp_path / "run")
    frame = load_results(tmp_path / "run")
    cell = json.loads(frame["config_json"].iloc[0])
    assert cell["sweep"]["options"]["tube"]["aligner"]["name"] == "window"
    assert frame["collect/expert_actions"].notna().all()
