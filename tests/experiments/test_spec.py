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
