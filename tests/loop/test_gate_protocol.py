"""The gate protocol's look at the rollouts: a gate defined here learns a value estimate from the iteration's
episodes (`Gate.observe`), reports it (`Gate.diagnostics` -> metrics `diagnostics/<name>`, the results store and
the report) and acts on it in the next iteration, in a sweep and in the host driver alike."""

import dataclasses
from typing import ClassVar

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from tubedagger.loop import Algorithm, Gate, GateScore, Params, RunParams, register, unregister


@struct.dataclass(kw_only=True)
class ValueParams(Params):
    RANGES: ClassVar = {"scale": (0.0, float("inf"))}
    scale: jax.Array | float = 1e6
    """Doubt = scale × |the value estimate|: with the default, any estimate other than 0 takes over."""


@struct.dataclass(kw_only=True)
class ValueState:
    value: jax.Array
    """() the mean return of every gated episode observed so far (a Monte-Carlo value of the start states)."""
    episodes: jax.Array
    """() how many gated episodes it has seen."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class ValueGate(Gate):
    """A toy gate that learns from rollouts: no doubt until it has seen an episode, then the expert acts."""

    name: ClassVar[str] = "value"
    Params: ClassVar[type] = ValueParams

    def init(self, key, *, spec, buffer, obs_mean, obs_std):
        return ValueState(value=jnp.zeros(()), episodes=jnp.zeros(()))

    def score(self, params, state, step_state, ctx, *, spec):
        doubt = params.scale * jnp.abs(state.value)
        return GateScore(enter=doubt, leave=doubt), step_state

    def thresholds(self, params):
        return jnp.float32(1.0), jnp.float32(0.5)

    def observe(self, params, state, key, *, episodes, collect, buffer, spec, member_actions):
        returns = jnp.sum(episodes.reward, axis=1)  # (B,): rewards are 0 after an episode's end
        n = jnp.sum(collect)
        total = state.value * state.episodes + jnp.sum(jnp.where(collect, returns, 0.0))
        return ValueState(value=total / (state.episodes + n), episodes=state.episodes + n)

    def diagnostics(self, params, state):
        return {"value": state.value, "episodes_seen": state.episodes}


@pytest.fixture
def value_algorithm():
    register(Algorithm(label="ValueGate", gate=ValueGate, summary="a value learned from rollouts"))
    yield
    unregister("value")


def check_value_iterations(value, seen, collect_reward, expert_actions, collect_steps):
    """Per-iteration arrays (2,) of a run with one collection episode per iteration."""
    np.testing.assert_allclose(value, [collect_reward[0], collect_reward[:2].mean()], rtol=1e-5)
    np.testing.assert_array_equal(seen, [1, 2])
    assert expert_actions[0] == 0  # nothing observed yet: no doubt in the first collection
    assert expert_actions[1] == collect_steps[1] > 0  # the learned value takes over from the first step


def test_a_gate_that_learns_from_rollouts_runs_in_a_sweep_and_reports_its_diagnostics(tmp_path, value_algorithm):
    from tubedagger.experiments.report import write_report
    from tubedagger.experiments import SweepConfig, load_results, run_sweep

    config = SweepConfig(name="value", env="nav2d", seeds=(0,), algorithms=("value",),
                         loop={"iterations": 2, "eval_episodes": 1, "train_steps": 10, "expert_episodes": 1,
                               "episode_length": 40, "collect_episodes": 1, "stop_after_solved": None})
    run_dir = run_sweep(config, tmp_path / "value").root
    rows = load_results(run_dir).sort_values("iteration")
    check_value_iterations(rows["diagnostics/value"].to_numpy(), rows["diagnostics/episodes_seen"].to_numpy(),
                           rows["collect/reward"].to_numpy(), rows["collect/expert_actions"].to_numpy(),
                           rows["collect/steps"].to_numpy())
    report = write_report(run_dir).read_text()
    assert "## Gate diagnostics" in report and "- ValueGate: episodes_seen 2; value " in report


def test_a_gate_that_learns_from_rollouts_runs_in_the_host_driver():
    from tubedagger.host.driver import HostDriver
    from tubedagger.host.toy import ENV_ID, point_mass_expert
    from tubedagger.loop import LoopConfig

    config = LoopConfig(iterations=2, eval_episodes=1, expert_episodes=1, collect_episodes=1, train_steps=10,
                        batch_size=32, hidden_sizes=(16,), stop_after_solved=None, solved_reward=29.0)
    gate = ValueGate()
    metrics = HostDriver(gymnasium.make(ENV_ID), point_mass_expert, gate=gate, config=config).run(
        0, RunParams(gate=gate.params()))
    check_value_iterations(metrics["diagnostics/value"], metrics["diagnostics/episodes_seen"],
                           metrics["collect/reward"], metrics["collect/expert_actions"], metrics["collect/steps"])
