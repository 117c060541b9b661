"""A tube's rollouts draw no key the env draws, and its claim holds on fresh samples of its own keys.

Held-out checks use their own sampler: reset keys from a seed no tube uses, executed-action noise from
numpy's generator, and a rollout written here (the noisy expert of the loop's supervisor mode).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.experiments.expert_tube import build_tube, resolve_expert
from tubedagger.tube.config import GoTubeConfig
from tubedagger.tube.systems import start_keys
from tubedagger.tube.tube import ratio

SIGMA, HORIZON, FRESH = 0.1, 60, 2000


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest |Pearson correlation| between a column of a (N, p) and a column of b (N, q)."""
    return float(np.abs(np.corrcoef(np.concatenate([a, b], axis=1).T)[: a.shape[1], a.shape[1]:]).max())


def test_noise_keys_are_independent_of_the_envs_reset_keys(pendulum):
    keys = jax.random.split(jax.random.PRNGKey(11), 4000)
    init_q = np.asarray(pendulum.sys.init_q)

    # Jitted: a vmapped Brax reset run op by op compiles each of its operations on its own.
    def offsets(reset_keys):
        return np.asarray(jax.jit(jax.vmap(lambda k: pendulum.reset(k).pipeline_state.q))(reset_keys)) - init_q

    def first_draws(noise_keys):
        return np.asarray(jax.jit(jax.vmap(lambda k: jax.random.normal(k, (1000, 1))[:2, 0]))(noise_keys))

    reset_keys, noise_keys = jax.jit(jax.vmap(start_keys))(keys)
    assert _correlation(offsets(reset_keys), first_draws(noise_keys)) < 4 / math.sqrt(len(keys))
    # The derivation before the fix, fold_in(reset_key, 1), is the key Brax's reset splits off: the test sees it.
    old = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    assert _correlation(offsets(keys), first_draws(old)) > 0.5


@pytest.fixture(scope="module")
def resolved():
    return resolve_expert("inverted_pendulum")


def _tube(resolved, **settings):
    tube, report, _ = build_tube(resolved, GoTubeConfig(mu=1.0, **settings), horizon=HORIZON, action_noise=SIGMA,
                                 seed=3)
    return tube, report


@pytest.fixture(scope="module")
def fresh_ratios(resolved):
    """A function tube -> (FRESH, HORIZON) ratios of fresh noisy-expert trajectories from our own keys."""
    from tubedagger.experts import expert_env

    env = expert_env(resolved.expert, episode_length=None)
    policy = resolved.expert.policy(deterministic=True)
    noise = np.random.default_rng(2026).normal(size=(FRESH, HORIZON, 1)).astype(np.float32)
    keys = jax.random.split(jax.random.PRNGKey(987654), FRESH)

    @jax.jit
    def observations(keys, noise):
        def one(key, z):
            def step(state, z_t):
                executed = jnp.clip(policy(state.obs, key) + SIGMA * z_t, -1.0, 1.0)
                stepped = env.step(state, executed)
                held = jax.tree_util.tree_map(lambda old, new: jnp.where(state.done > 0, old, new), state, stepped)
                return held, state.obs

            return jax.lax.scan(step, env.reset(key), z)[1]

        return jax.vmap(one)(keys, noise)

    obs = observations(keys, jnp.asarray(noise))
    steps = jnp.arange(HORIZON)

    def ratios(tube):
        return np.asarray(jax.vmap(lambda y: jax.vmap(lambda t, x: ratio(tube, t, x))(steps, y))(obs))

    return ratios


def _tolerance(p: float) -> float:
    return 3 * math.sqrt(p * (1 - p) / FRESH)


def test_a_claim_tube_holds_its_joint_claim_on_fresh_samples_and_is_tighter_than_the_max(resolved, fresh_ratios):
    claim, report = _tube(resolved, statement="joint", quantile="claim")
    widest, _ = _tube(resolved, statement="joint", quantile="max")
    assert report.order_rank == 438 and report.joint_scale == "calibrated"
    inside_claim = np.mean(fresh_ratios(claim).max(axis=1) <= 1.0)
    inside_max = np.mean(fresh_ratios(widest).max(axis=1) <= 1.0)
    assert inside_claim >= 0.8 - _tolerance(0.8)  # the claim, from the claimed set, with independent noise
    assert inside_claim < 0.95 < inside_max  # the radius comes from k, not from the largest score


def test_a_per_step_claim_tube_holds_each_step_on_fresh_samples(resolved, fresh_ratios):
    tube, report = _tube(resolved, statement="per-step", quantile="claim")
    per_step = np.mean(fresh_ratios(tube) <= 1.0, axis=0)  # (HORIZON,)
    assert per_step[1:].min() >= 0.8 - _tolerance(0.8)
    assert np.median(per_step[1:]) < 0.95
    np.testing.assert_allclose(report.per_step_radius, np.asarray(tube.radius), rtol=1e-6)


def test_a_state_tube_is_over_the_physical_state(resolved):
    from tubedagger.envs.state import physical_state
    from tubedagger.experiments.expert_tube import expert_closed_loop
    from tubedagger.experts import expert_env

    system = expert_closed_loop(resolved, horizon=5, space="state")
    assert system.coordinates == "state"
    env = expert_env(resolved.expert, episode_length=None)
    key = jax.random.PRNGKey(4)
    ys = np.asarray(jax.jit(system.reset_trajectory)(key, False))
    start = env.reset(start_keys(key)[0])
    np.testing.assert_allclose(ys[0], np.asarray(physical_state(env, start)), atol=1e-6)
