"""Golden metrics: fixed seeds on nav2d, every gate, identical to those recorded before the architecture refactor.

`golden/nav2d_metrics.npz` was written by the loop before gates owned their
parameters and before the step function was shared (same keys, same
sizes). Metrics added since (collect/expert_queries, ...) are not in it.
Integers must match exactly; floats to float32 rounding of one machine to
another (rtol 1e-5).
"""

from pathlib import Path

import jax
import numpy as np
import pytest
from loop_helpers import rollout_tube

from tubedagger.loop import LoopConfig, RunParams, get_algorithm, make_run

GOLDEN = Path(__file__).parent / "golden" / "nav2d_metrics.npz"
# The golden run scaled the novice's inputs by the expert's statistics, the default then.
CONFIG = LoopConfig(iterations=2, episode_length=60, eval_episodes=2, expert_episodes=1, train_steps=20,
                    batch_size=32, collect_episodes=2, obs_normalizer="expert")


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def short_tube(nav2d, nav2d_expert):
    return rollout_tube(nav2d, nav2d_expert, jax.random.PRNGKey(7), horizon=60)


# The golden run's settings where a default changed on purpose since (issue 11: DAgger's linear schedule,
# Menda et al.'s independent ensemble thresholds): golden name -> (algorithm, options).
SETUPS = {"ensemble": ("ensemble-hysteresis", {}), "dagger": ("dagger", {"schedule": "exponential"})}


# Each gate is its own compiled program (~15 s here): three in the default suite, the rest with -m slow.
SLOW = pytest.mark.slow


@pytest.mark.parametrize("name", ["tube", "lazy", "dagger", pytest.param("safe", marks=SLOW),
                                  pytest.param("ensemble", marks=SLOW), pytest.param("distance", marks=SLOW),
                                  pytest.param("bc", marks=SLOW)])
def test_metrics_match_the_golden_run(name, golden, nav2d, nav2d_expert, short_tube):
    algorithm_name, options = SETUPS.get(name, (name, {}))
    algorithm = get_algorithm(algorithm_name)
    gate = algorithm.make_gate(options, tube=short_tube if algorithm.needs_tube else None)
    run = jax.jit(make_run(nav2d, nav2d_expert, gate=gate, config=algorithm.loop_config(CONFIG)))
    metrics = jax.device_get(run(jax.random.PRNGKey(3), RunParams(gate=algorithm.default_params())))
    expected = {key.split("|", 1)[1]: value for key, value in golden.items() if key.startswith(f"{name}|")}
    assert expected, f"no golden metrics for {name}"
    for key, value in expected.items():
        got = np.asarray(metrics[key])
        if np.issubdtype(value.dtype, np.floating):
            np.testing.assert_allclose(got, value, rtol=1e-5, atol=1e-5, err_msg=f"{name}: {key}")
        else:
            np.testing.assert_array_equal(got, value, err_msg=f"{name}: {key}")
