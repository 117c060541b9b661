"""One ExperimentSpec behind a sweep config and a host run spec: the shared fields are checked once, alike."""

import pytest

from tubedagger.experiments import SweepConfig
from tubedagger.experiments.spec import ExperimentSpec
from tubedagger.host.experiment import HostRunSpec


def sweep(**fields):
    return SweepConfig(**{"name": "s", "env": "nav2d", "algorithms": ("bc",), **fields})


def host_run(**fields):
    return HostRunSpec(**{"env_id": "Pendulum-v1", "expert": "m:f", "algorithms": ("bc",), **fields})


@pytest.mark.parametrize("fields, message", [
    ({"seeds": (0, 0)}, r"seeds = \[0, 0\]; expected distinct integers, at least one"),
    ({"seeds": ()}, r"seeds = \[\]; expected distinct integers, at least one"),
    ({"seeds": (1, -2)}, r"seeds entry -2; allowed: integers >= 0"),
    ({"seeds": "0"}, r"seeds = '0'; allowed: a list"),
    ({"algorithms": ()}, r"algorithms is empty; give at least one registered algorithm"),
    ({"algorithms": ("bc", "bc")}, r"algorithms = \['bc', 'bc'\] lists one twice"),
    ({"algorithms": ("nope",)}, r"unknown algorithm 'nope'"),
    ({"params": {"dagger": {}}}, r"params for 'dagger', which is not in algorithms \['bc'\]"),
    ({"options": {"bc": 3}}, r"options.bc must be a table of name = value, got 3"),
    ({"novice": "last"}, r"novice = 'last'; allowed: final, best, or none"),
    ({"name": ""}, r"name = ''; allowed: a non-empty string"),
])
@pytest.mark.parametrize("make", [sweep, host_run], ids=["sweep", "host-run"])
def test_both_specs_refuse_the_same_mistake_in_the_same_words(make, fields, message):
    with pytest.raises(ValueError, match=message):
        make(**fields)


def test_both_specs_are_experiment_specs_with_their_own_defaults():
    a, b = sweep(), host_run()
    assert isinstance(a, ExperimentSpec) and isinstance(b, ExperimentSpec)
    assert (a.seeds, b.seeds) == ((0, 1, 2, 3, 4), (0,)) and (a.name, b.name) == ("s", "host")
    assert host_run(seeds=[2, 1]).seeds == (2, 1)  # lists from TOML or the CLI become tuples


def count_parameter_builds(monkeypatch) -> list[str]:
    """Every `Algorithm.params` call from now on, by algorithm name."""
    from tubedagger.loop.algorithms import Algorithm

    built, original = [], Algorithm.params

    def params(self, **values):
        built.append(self.name)
        return original(self, **values)

    monkeypatch.setattr(Algorithm, "params", params)
    return built


def test_a_sweep_builds_each_settings_parameters_once_and_its_cells_run_those_objects(monkeypatch, tmp_path):
    from tubedagger.experiments import load_results, plan, run_sweep

    built = count_parameter_builds(monkeypatch)
    config = SweepConfig(name="once", env="nav2d", seeds=(0, 1), algorithms=("distance", "bc"),
                         thresholds={"distance": ((0.1, 0.5), (0.5, 1.0))},
                         loop={"iterations": 1, "eval_episodes": 1, "train_steps": 5, "expert_episodes": 1})
    assert built == ["distance", "distance", "bc"]  # one per setting: the grid's two pairs, BC's defaults
    cells = plan(config, "hash")
    expected = [p for a in config.algorithms for p in config.run_params(a) for _ in config.seeds]
    assert all(cell.run_params is p for cell, p in zip(cells, expected, strict=True))
    assert [c.params for c in cells[:4:2]] == [{"beta_minus": 0.1, "beta_plus": 0.5}, {"beta_minus": 0.5,
                                                                                      "beta_plus": 1.0}]
    results = load_results(run_sweep(config, tmp_path / "run").root)
    assert built == ["distance", "distance", "bc"]  # planning, compiling and running consume them
    assert sorted(results["beta_plus"].dropna().unique()) == [0.5, 1.0] and results["cell_id"].nunique() == 6
