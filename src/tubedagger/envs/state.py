"""Read and set an environment's physical state vector, through any wrapper chain.

A reach-tube samples initial states around the nominal initial state and
starts a rollout from each, so every env needs the same operations, all
jittable and vmappable:

  x = physical_state(env, state)   # (n,)
  state = reset_to(env, x)         # a State whose episode starts at x
  x0 = nominal_state(env)          # (n,), the centre of the reset noise

The physical state is x = (q, qd) concatenated: for Brax envs the
generalised positions and velocities of the pipeline state (n = q_size +
qd_size), for nav2d (px, py, vx, vy). The innermost env supplies them
through the env protocol (`tubedagger.envs.protocol`); this module walks the
wrappers, so setting a state recomputes the observation through every
observation mask and keeps the wrappers' bookkeeping. `observation_size` is the
other size every layer asks of an env (the registry's facts, the masks, the novice).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

from tubedagger.envs.protocol import physical_env


def state_sizes(env: Env) -> tuple[int, int]:
    """(position size, velocity size) of the physical state."""
    return tuple(int(n) for n in physical_env(env).state_sizes())


def state_size(env: Env) -> int:
    """Length n of the physical state vector."""
    return sum(state_sizes(env))


def observation_size(env: Env) -> int:
    """Length of an env's observation, from a trace of `env.reset` (shapes only, nothing runs).

    Brax's own `env.observation_size` runs reset eagerly, op by op: for
    inverted_pendulum that is 7-11 s on a CPU, against ~0.4 s for this trace.
    """
    return int(jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1])


def physical_parts(env: Env, pipeline_state) -> tuple[jax.Array, jax.Array]:
    """(q, qd) of a pipeline state."""
    return physical_env(env).physical_parts(pipeline_state)


def physical_state(env: Env, state: State) -> jax.Array:
    """The physical state x = concat(q, qd), shape (n,), of an env state."""
    return jnp.concatenate(physical_parts(env, state.pipeline_state))


def nominal_state(env: Env) -> jax.Array:
    """The nominal initial state, shape (n,): the centre of the reset noise."""
    return physical_env(env).nominal_state()


def reset_to(env: Env, x: jax.Array, key: jax.Array | None = None) -> State:
    """Start an episode of `env` from the physical state x, shape (n,).

    `key` only feeds the wrappers' own reset bookkeeping (the physics and the
    observation are fully determined by x; Brax quaternions are normalised).
    """
    n = state_size(env)
    if x.shape != (n,):
        raise ValueError(f"physical state has shape {x.shape}; expected ({n},) = (q_size + qd_size,)")
    return _reset_to(env, x, jax.random.PRNGKey(0) if key is None else key)


def _reset_to(env: Env, x: jax.Array, key: jax.Array) -> State:
    if not isinstance(env, Wrapper):
        return physical_env(env).reset_to(x, key)
    inner = _reset_to(env.env, x, key)
    mask_obs = getattr(env, "mask_obs", None)
    if mask_obs is not None:  # an observation mask: the same state, another observation
        return inner.replace(obs=mask_obs(inner))
    # Let the wrapper build its bookkeeping (episode step counters, ...), then
    # put the inner episode start in place.
    outer = env.reset(key)
    info = dict(outer.info)
    if "first_pipeline_state" in info:  # brax AutoResetWrapper
        info["first_pipeline_state"] = inner.pipeline_state
        info["first_obs"] = inner.obs
    return outer.replace(pipeline_state=inner.pipeline_state, obs=inner.obs, metrics=inner.metrics, info=info)
