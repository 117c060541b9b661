"""Sweep configs: parsing (TOML, YAML), validation with errors naming the bad key, presets."""

import pytest

from tubedagger.experiments import PRESETS, load_sweep_config, sweep_from_dict
from tubedagger.experiments.config import PAPER_DISTANCE_GRID, PAPER_TUBE_GRID
from tubedagger.loop.config import LoopConfig

TOML = """
name = "mine"
env = "nav2d"
seeds = [0, 1]
algorithms = ["tube", "distance", "bc"]
tube_variants = ["obs", "obs+action"]

[thresholds]
tube = [[0.5, 0.8]]
distance = [[0.1, 1.0], [1, 3]]

[tube]
gamma = 0.1
bound = "order"

[loop]
iterations = 3

[loop_params]
sigma = 0.2

[params.bc]

[options.distance]
"""


def test_toml_and_yaml_give_the_same_config(tmp_path):
    import yaml
    import tomllib

    toml_path = tmp_path / "s.toml"
    toml_path.write_text(TOML)
    yaml_path = tmp_path / "s.yaml"
    yaml_path.write_text(yaml.safe_dump(tomllib.loads(TOML)))
    config = load_sweep_config(toml_path)
    assert config == load_sweep_config(yaml_path)
    assert config.thresholds == {"tube": ((0.5, 0.8),), "distance": ((0.1, 1.0), (1.0, 3.0))}
    assert config.tube.gamma == 0.1 and config.loop == LoopConfig(iterations=3) and config.loop_params == {"sigma": 0.2}
    assert config.loop_config("dagger").label_all and not config.loop_config("tube").label_all
    assert sweep_from_dict(config.to_dict()) == config


@pytest.mark.parametrize("change, message", [
    ({"colour": "red"}, "unknown key 'colour' in the sweep config"),
    ({"tube": {"gama": 0.1}}, "unknown key 'gama' in tube"),
    ({"tube": {"action_noise": -1.0}}, "tube.action_noise = -1.0; allowed: a finite number >= 0"),
    ({"tube": {"horizon": 0}}, "tube.horizon = 0; allowed: an int >= 1"),
    ({"loop": {"iteratons": 3}}, "unknown key 'iteratons' in loop"),
    ({"hparams": {"sigma": 1.0}}, "unknown key 'hparams' .* sigma in \\[loop_params\\]"),
    ({"loop_params": {"beta": 1.0}}, "unknown key 'beta' in loop_params"),
    ({"loop_params": {"sigma": -1.0}}, r"\[loop_params\] sigma = -1; allowed: sigma >= 0"),
    # Every numeric field is finite and range-checked, the message naming the table, the field and the value.
    ({"loop_params": {"sigma": float("inf")}}, r"\[loop_params\] sigma = inf; allowed: sigma >= 0, finite"),
    ({"loop": {"solved_reward": float("nan")}}, r"\[loop\] solved_reward = nan; must be None or a finite number"),
    ({"loop": {"learning_rate": float("inf")}}, r"\[loop\] learning_rate = inf; must be a finite number"),
    ({"tube": {"gamma": 2.0}}, r"\[tube\] gamma = 2.0; it must be a number in \(0, 1\)"),
    ({"tube": {"batch_size": -5}}, r"\[tube\] batch_size = -5"),
    ({"algorithms": ["tube"], "thresholds": {}, "params": {"tube": {"beta_plus": float("inf")}}, "options": {}},
     r"\[params.tube\] beta_plus = inf; allowed: beta_plus >= 0, finite"),
    ({"algorithms": ["tube"], "thresholds": {}, "params": {"tube": {"beta_minus": 0.9}}, "options": {}},
     r"\[params.tube\] beta_minus = 0.9 > beta_plus = 0.8"),
    ({"params": {"distance": {"beta_minus": 0.7}}}, "params.distance.beta_minus and thresholds.distance both set"),
    ({"params": {"bc": {"beta_minus": 0.7}}}, "algorithm 'bc' has no parameter 'beta_minus'; allowed: none"),
    ({"params": {"lazy": {"tau_sup": 0.1}}}, "params for 'lazy', which is not in algorithms"),
    ({"algorithms": ["tube", "dagger"], "thresholds": {"tube": [[0.5, 0.8]]},
      "params": {"dagger": {"beta0": 2.0}}, "options": {}}, "beta0 = 2; allowed: 0 <= beta0 <= 1"),
    ({"algorithms": ["tube", "dagger"], "thresholds": {"tube": [[0.5, 0.8]]},
      "options": {"dagger": {"schedule": "cosine"}}, "params": {}}, "dagger schedule 'cosine'; allowed: linear, exponential"),
    ({"options": {"distance": {"members": 3}}}, "algorithm 'distance' has no option 'members'; allowed: none"),
    ({"algorithms": "tube"}, "algorithms = 'tube'; allowed: a list"),
    ({"seeds": [0.5]}, "seeds entry 0.5; allowed: integers >= 0"),
    ({"seeds": [True]}, "seeds entry True"),
    ({"thresholds": {"tube": [[float("nan"), 0.5]]}}, "thresholds.tube entry nan; allowed: a number"),
    ({"loop": {"iterations": True}}, r"\[loop\] iterations = True"),
    ({"loop": {"expert_episodes": 0}}, "algorithm 'bc' learns from the expert demonstrations only"),
    # Once a config that failed 21 s into the sweep, after writing a cell: now refused when built.
    ({"algorithms": ["bc", "distance"], "thresholds": {}, "params": {"distance": {"beta_minus": 0.7}}, "options": {}},
     "beta_minus = 0.7 > beta_plus = 0.5"),
    ({"algorithms": ["tube", "magic"]}, "unknown algorithm 'magic'"),
    ({"thresholds": {"tube": [[0.9, 0.5]]}}, "beta_minus = 0.9 > beta_plus = 0.5"),
    ({"thresholds": {"tube": [[0.5, 0.8], [0.5, 0.8]]}}, "lists a pair twice"),
    ({"thresholds": {"lazy": [[0.1, 0.5]]}}, "thresholds for 'lazy', which is not in algorithms"),
    ({"algorithms": ["tube", "lazy"], "thresholds": {"lazy": [[0.1, 0.5]]}, "params": {}, "options": {}},
     "thresholds for 'lazy', which has no \\(beta_minus, beta_plus\\); allowed: tube"),
    ({"tube_variants": ["actions"]}, "unknown tube variant 'actions'"),
    ({"env": "moon"}, "moon"),
    ({"loop": {"iterations": 0}}, "iterations"),
    ({"seeds": [1, 1]}, "distinct"),
])
def test_bad_configs_name_the_bad_value(change, message):
    import tomllib

    data = {**tomllib.loads(TOML), **change}
    with pytest.raises(ValueError, match=message):
        sweep_from_dict(data)


def test_missing_required_keys_and_bad_files(tmp_path):
    with pytest.raises(ValueError, match="lacks 'env'"):
        sweep_from_dict({"name": "x"})
    (tmp_path / "s.json").write_text("{}")
    with pytest.raises(ValueError, match="suffix"):
        load_sweep_config(tmp_path / "s.json")
    (tmp_path / "bad.toml").write_text("name = ")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_sweep_config(tmp_path / "bad.toml")
    with pytest.raises(ValueError, match="preset"):
        load_sweep_config(tmp_path / "missing.toml")


def test_presets_cover_the_papers_envs_with_its_grids():
    for env in ("inverted_pendulum", "inverted_double_pendulum", "ant", "halfcheetah", "humanoid",
                "humanoidstandup", "pusher", "reacher", "hopper", "nav2d"):
        preset = load_sweep_config(env)
        assert preset is PRESETS[env] and preset.env == env and len(preset.seeds) == 5
        tube_grid = PAPER_TUBE_GRID + (((0.2, 0.7),) if env == "nav2d" else ())
        assert preset.thresholds["tube"] == tube_grid and preset.thresholds["distance"] == PAPER_DISTANCE_GRID
        # The paper's two variants; where the observations leave out the root position also the state tube.
        assert preset.tube_variants == ("obs", "obs+action") + (("state",) if env in ("ant", "halfcheetah") else ())
        assert (preset.tube.gamma, preset.tube.mu_used, preset.tube.radius, preset.tube.batch_size) == (0.2, 1.0, 0.1, 512)
        assert (preset.tube.bound, preset.tube.statement, preset.tube.initial_set) == ("order", "joint", None)
        # The raw observations where they were measured to serve (the demo's env, nav2d); the expert's statistics
        # beyond, where the raw ones fail (BENCHMARKS-HISTORY.md "The novice's inputs").
        expected = "none" if env in ("inverted_pendulum", "nav2d") else "expert"
        assert preset.loop_config("tube").obs_normalizer == expected


def test_the_shipped_sweep_files_are_valid_configs():
    """docs/robustness/*.toml (BENCHMARKS-HISTORY.md "Threshold robustness") validate as printed."""
    from pathlib import Path

    from tubedagger.experiments import load_sweep_config

    files = sorted((Path(__file__).resolve().parents[2] / "docs" / "robustness").glob("*.toml"))
    assert len(files) == 2
    for path in files:
        config = load_sweep_config(path)
        assert config.algorithms == ("tube", "distance", "lazy-distance") and len(config.thresholds["tube"]) == 4
