"""Helpers of the loop tests: tubes built from expert rollouts.

They stand in for GoTube's tubes (which another module builds): balls
around the mean of expert rollouts started on a sphere of radius r0 around
the nominal initial state, with radius mu times the largest sample distance,
as GoTube's r_t = mu * max distance with an identity metric.
"""

import jax
import jax.numpy as jnp

from tubedagger.envs import nominal_state, reset_to, rollout_from
from tubedagger.tube import ball_tube


def rollout_tube(env, expert, key, *, horizon: int, samples: int = 32, r0: float = 0.1, mu: float = 1.1):
    """A ball tube (horizon slices) around `samples` expert rollouts from the sphere B(x0, r0)."""
    policy = expert.policy()
    x0 = nominal_state(env)
    direction = jax.random.normal(key, (samples, x0.shape[0]))
    starts = x0 + r0 * direction / jnp.linalg.norm(direction, axis=1, keepdims=True)

    def one(x, k):
        return rollout_from(env, policy, reset_to(env, x), k, horizon)[1].obs

    obs = jax.jit(jax.vmap(one))(starts, jax.random.split(key, samples))
    center = obs.mean(0)
    spread = jnp.linalg.norm(obs - center, axis=-1).max(0)
    return ball_tube(jnp.arange(horizon) * env.dt, center, mu * jnp.maximum(spread, 1e-3))
