"""Rollouts and episode returns for any `(obs, key) -> action` policy.

Episodes have a fixed number of steps so that they jit and vmap; after the
first `done` the remaining steps are masked out of the return.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

Policy = Callable[[jax.Array, jax.Array], jax.Array]
"""One call shape for every policy: (obs (obs_size,), key) -> action (act_size,)."""


class Trajectory(NamedTuple):
    """One episode; leading axis T = number of steps."""

    obs: jax.Array
    """(T, obs_size) observation before each action."""
    action: jax.Array
    """(T, act_size) action taken."""
    reward: jax.Array
    """(T,) reward, 0 after the episode ended."""
    alive: jax.Array
    """(T,) 1.0 while the episode had not ended before this step."""
    final_done: jax.Array
    """() 1.0 if the episode ended (termination or truncation) within T steps."""


def rollout_from(env: Env, policy: Policy, state: State, key: jax.Array, num_steps: int) -> tuple[State, Trajectory]:
    """Run `policy` for `num_steps` steps from `state` (unbatched)."""

    def step(carry, step_key):
        state, alive = carry
        action = policy(state.obs, step_key)
        next_state = env.step(state, action)
        out = (state.obs, action, alive * next_state.reward, alive)
        return (next_state, alive * (1.0 - next_state.done)), out

    keys = jax.random.split(key, num_steps)
    (final, alive), (obs, actions, rewards, alives) = jax.lax.scan(step, (state, jnp.ones(())), keys)
    return final, Trajectory(obs, actions, rewards, alives, 1.0 - alive)


def noisy_expert_action(expert_action: jax.Array, noise: jax.Array, *, low: float, high: float) -> jax.Array:
    """clip(a* + σ z, low, high) (action_size,), `noise` = σ z: the expert's executed action in the loop's
    supervisor mode.

    The one definition: the interactive loop's supervised steps (`loop.step.executed_action`), the noisy
    expert's tubes (`tube.systems.env_rollout`) and their diagnosis run it, so a tube of the noisy expert
    is a tube of what the loop executes (tests/loop/test_drivers_agree.py rolls both out from one key).
    """
    return jnp.clip(expert_action + noise, low, high)


def episode_keys(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(the env's reset key, the policy's key) of `episode`'s key: the host driver's demonstrations reset
    from the same key (its seed), so that both drivers of the loop start their demonstrations alike."""
    reset_key, policy_key = jax.random.split(key)
    return reset_key, policy_key


def episode(env: Env, policy: Policy, key: jax.Array, num_steps: int) -> Trajectory:
    """One episode from the env's reset distribution."""
    reset_key, policy_key = episode_keys(key)
    return rollout_from(env, policy, env.reset(reset_key), policy_key, num_steps)[1]


def episode_returns(env: Env, policy: Policy, key: jax.Array, num_episodes: int, num_steps: int) -> jax.Array:
    """Undiscounted returns, shape (num_episodes,), of parallel episodes."""
    keys = jax.random.split(key, num_episodes)
    trajs = jax.vmap(lambda k: episode(env, policy, k, num_steps))(keys)
    return trajs.reward.sum(axis=-1)


def random_policy(action_size: int) -> Policy:
    """Uniform random actions in [-1, 1]^action_size."""
    return lambda obs, key: jax.random.uniform(key, (action_size,), minval=-1.0, maxval=1.0)
