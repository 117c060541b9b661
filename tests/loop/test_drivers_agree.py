"""The two drivers of Algorithm 1 are one algorithm: the host driver on a Brax env stepped from Python and the
compiled loop on the same env give the same metrics for the same keys, for every gate of the golden runs.

The compiled side is the golden run (`loop_helpers.golden_metrics`), which `test_golden` checks against
`golden/nav2d_metrics.npz`: the host driver is checked against that file, so the loop is compiled once per gate
in the suite, not twice. The Brax env is wrapped twice, so that both drivers draw the same reset states:

* host side (`host.compiled_env.CompiledHostEnv`, what `host-run nav2d` steps): a Gymnasium-style env whose
  `reset(seed=s)` is `env.reset(PRNGKey(s))` and whose `step` reports a failed done as `terminated`, any other
  done (nav2d's goal) as `truncated`;
* compiled side (`loop_helpers.SeededReset`): `reset(key)` is `env.reset(PRNGKey(randint(key)))`, the seed the
  host driver draws from the same key (`loop.step.reset_seed`).

Only the float rounding may differ (the pieces are compiled separately): counts must agree exactly, floats to
float32 tolerance. The golden runs are 2 iterations, too short for the stop rule (solved in
`stop_after_solved` evaluations in a row); one more run per driver takes the run skeleton past it, with the
best novice kept.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from loop_helpers import GOLDEN_SETUPS, SeededReset, golden_config, golden_tube
from test_golden import golden_run

from tubedagger.host.compiled_env import CompiledHostEnv
from tubedagger.host.driver import HostDriver
from tubedagger.loop import LoopConfig, RunParams, get_algorithm, make_run


class ExpertOnHost:
    """The checkpoint's deterministic policy as a host expert, with its observation statistics."""

    def __init__(self, expert):
        policy = expert.policy(deterministic=True)
        self._act = jax.jit(lambda obs: policy(obs, jax.random.PRNGKey(0)))
        self.obs_mean = np.asarray(expert.normalizer.mean)
        self.obs_std = np.asarray(expert.normalizer.std)

    def __call__(self, obs):
        return np.asarray(self._act(jnp.asarray(obs, jnp.float32)))


@pytest.fixture(scope="module")
def tube(nav2d, nav2d_expert):
    return golden_tube(nav2d, nav2d_expert)


@pytest.mark.parametrize("name", list(GOLDEN_SETUPS))
def test_the_host_driver_and_the_compiled_loop_compute_the_same_metrics(name, nav2d, nav2d_expert, tube):
    algorithm_name, options = GOLDEN_SETUPS[name]
    algorithm = get_algorithm(algorithm_name)
    gate = algorithm.make_gate(options, tube=tube if algorithm.needs_tube else None)
    params = RunParams(gate=algorithm.default_params())
    compiled = golden_run(name)
    host = HostDriver(CompiledHostEnv(nav2d), ExpertOnHost(nav2d_expert), gate=gate,
                      config=golden_config(algorithm)).run(3, params)
    _assert_same_metrics(host, compiled, name)
    assert host["collect/expert_actions"].sum() > 0 or not gate.interactive


def _assert_same_metrics(host: dict, compiled: dict, name: str) -> None:
    shared = sorted(set(compiled) & set(host) - {"novice", "dataset"})
    assert {"eval/reward", "collect/expert_actions", "collect/switches", "run/expert_actions_until_solved"} <= set(shared)
    for key in shared:
        got, want = np.asarray(host[key]), np.asarray(compiled[key])
        if np.issubdtype(want.dtype, np.floating):
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4, err_msg=f"{name}: {key}")
        else:
            np.testing.assert_array_equal(got, want, err_msg=f"{name}: {key}")


STOPPING = dict(iterations=4, stop_after_solved=2, solved_reward=50.0)
"""A budget the tube gate's run solves (nav2d's evaluation reward is ~60 after an iteration) twice in a row
before it ends: the stop rule masks the last iterations."""


def test_both_drivers_stop_alike_and_keep_the_same_best_novice(nav2d, nav2d_expert, tube):
    algorithm = get_algorithm("tube")
    gate = algorithm.make_gate({}, tube=tube)
    config = dataclasses.replace(golden_config(algorithm), **STOPPING)
    params = RunParams(gate=algorithm.default_params())
    run = make_run(SeededReset(nav2d), nav2d_expert, gate=gate, config=config, keep_novice="best")
    compiled = jax.device_get(jax.jit(run)(jax.random.PRNGKey(3), params))
    host = HostDriver(CompiledHostEnv(nav2d), ExpertOnHost(nav2d_expert), gate=gate, config=config).run(
        3, params, keep_novice="best")
    active = np.asarray(compiled["iteration/active"])
    assert active[0] and not active.all(), active  # the stop rule ended the run before its budget
    _assert_same_metrics(host, compiled, "tube, stopped")
    for got, want in zip(jax.tree_util.tree_leaves(host["novice"]), jax.tree_util.tree_leaves(compiled["novice"])):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-4)
    # The same dataset: its rows, who acted at each, and their iteration, episode and step.
    for (path, want), got in zip(jax.tree_util.tree_leaves_with_path(compiled["dataset"]),
                                 jax.tree_util.tree_leaves(host["dataset"])):
        got, want = np.asarray(got), np.asarray(want)
        assert got.dtype == want.dtype and got.shape == want.shape, jax.tree_util.keystr(path)
        if np.issubdtype(want.dtype, np.floating):
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4, err_msg=jax.tree_util.keystr(path))
        else:
            np.testing.assert_array_equal(got, want, err_msg=jax.tree_util.keystr(path))
    assert int(compiled["dataset"].size) > int(np.sum(compiled["run/demo_queries"]))  # labels beyond the demos


def test_a_noisy_expert_tube_rolls_out_what_the_loops_supervisor_mode_executes(nav2d, nav2d_expert):
    """The same episode key gives the same trajectory in the loop's supervisor mode (the expert acting at
    every step: the distance oracle with (β−, β+) = (0, 0): it takes over at any distance, never hands back) and in a noisy-expert tube's rollout
    (`tube.systems.env_rollout`, the primitive `env_closed_loop` rolls out) from the loop's reset key and noise."""
    from tubedagger.loop import run as loop_run
    from tubedagger.loop.gates import DistanceGate, DistanceParams
    from tubedagger.loop.step import episode_randomness
    from tubedagger.tube.systems import env_rollout

    horizon = 60
    s = loop_run._setup(nav2d, nav2d_expert, DistanceGate(), LoopConfig(episode_length=horizon, iterations=1), None)
    params = RunParams(gate=DistanceParams(beta_minus=0.0, beta_plus=0.0)).as_arrays()
    novice_state, gate_state = s.core.init(jax.random.PRNGKey(1), jax.random.PRNGKey(2), s.core.empty_buffer(), None)
    episode_key = jax.random.PRNGKey(5)
    record = jax.jit(lambda k: loop_run._episode(s, novice_state, gate_state, params, jnp.int32(0), k,
                                                 jnp.asarray(True)))(episode_key)
    alive = np.asarray(record.alive) > 0
    assert alive.sum() > 10 and np.asarray(record.expert_acts)[alive].all()

    reset_key, _, unit_noise = episode_randomness(episode_key, horizon, s.spec.action_size)
    policy = nav2d_expert.policy(deterministic=True)
    tube_obs = jax.jit(lambda: env_rollout(nav2d, policy, nav2d.reset(reset_key), params.loop.sigma * unit_noise,
                                           noisy=True))()
    np.testing.assert_allclose(np.asarray(tube_obs)[alive], np.asarray(record.obs)[alive], rtol=1e-5, atol=1e-5)
    # Without the noise the trajectories part: the test sees the noise.
    plain = jax.jit(lambda: env_rollout(nav2d, policy, nav2d.reset(reset_key), 0.0 * unit_noise, noisy=False))()
    assert np.abs(np.asarray(plain)[alive] - np.asarray(record.obs)[alive]).max() > 1e-3
