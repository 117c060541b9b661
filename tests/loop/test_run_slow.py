"""End-to-end on inverted_pendulum (solved: 1000) and the remaining gates on nav2d; `-m slow`.

inverted_pendulum compiles in ~20 s per run and needs 1000-step episodes
(the solved reward is 1000 steps alive), so each gate here takes ~45 s.
"""

import dataclasses

import jax
import numpy as np
import pytest

from loop_helpers import rollout_tube
from tubedagger.loop import (
    BCGate,
    DAggerGate,
    DistanceGate,
    EnsembleGate,
    LazyGate,
    LoopConfig,
    RunParams,
    SafeGate,
    TubeGate,
    make_run,
)

pytestmark = pytest.mark.slow

# Two demonstrations of a stable expert cover almost no states (the pole
# hardly moves), so behavioural cloning alone rarely balances for 1000 steps.
PENDULUM = LoopConfig(iterations=8, episode_length=1000, eval_episodes=8, expert_episodes=2, train_steps=300)
SEEDS = 2


@pytest.fixture(scope="module")
def pendulum_tube(pendulum, pendulum_expert):
    return rollout_tube(pendulum, pendulum_expert, jax.random.PRNGKey(7), horizon=1000)


def _solve(env, expert, gate, config, seeds=SEEDS):
    run = jax.jit(jax.vmap(make_run(env, expert, gate=gate, config=config), in_axes=(0, None)))
    return jax.device_get(run(jax.random.split(jax.random.PRNGKey(0), seeds), RunParams(gate=gate.params())))


@pytest.mark.parametrize("name", ["tube", "lazy", "ensemble", "dagger"])
def test_pendulum_reaches_1000(pendulum, pendulum_expert, pendulum_tube, name):
    gate = {"tube": lambda: TubeGate(tube=pendulum_tube), "lazy": LazyGate, "ensemble": EnsembleGate,
            "dagger": DAggerGate}[name]()
    config = dataclasses.replace(PENDULUM, label_all=name == "dagger")
    metrics = _solve(pendulum, pendulum_expert, gate, config)
    assert np.all(metrics["run/solved"]), metrics["eval/reward"]
    assert np.all(metrics["run/best_eval_reward"] == 1000.0)
    assert np.all(metrics["run/switches_until_solved"] >= 0)
    # Every gate but the oracle-free lazy classifier hands over at least once along the way.
    if name != "lazy":
        assert np.all(np.sum(metrics["collect/expert_actions"], axis=-1) > 0)


@pytest.mark.parametrize("gate", [SafeGate(), DistanceGate(), BCGate()], ids=["safe", "distance", "bc"])
def test_nav2d_other_gates_reach_150(nav2d, nav2d_expert, gate):
    config = LoopConfig(iterations=4, episode_length=110, eval_episodes=4, expert_episodes=2, train_steps=200)
    metrics = _solve(nav2d, nav2d_expert, gate, config)
    assert np.all(metrics["run/solved"]), metrics["eval/reward"]
    if gate.name == "bc":
        assert np.all(metrics["collect/expert_actions"] == 0) and np.all(metrics["collect/labels"] == 0)
        assert np.all(metrics["data/size"] == metrics["data/size"][..., :1])  # the dataset never grows
