"""Read and set an environment's physical state vector.

A reach-tube samples initial states on a ball around the nominal initial
state and starts a rollout from each, so every env needs the same three
operations, all jittable and vmappable:

  x = physical_state(env, state)   # (n,)
  state = reset_to(env, x)         # a State whose episode starts at x
  x0 = nominal_state(env)          # (n,), the centre of the reset noise

The physical state is x = (q, qd) concatenated: for Brax envs the
generalised positions and velocities of the pipeline state (n = q_size +
qd_size), for nav2d (px, py, vx, vy). Setting it recomputes the observation
through every observation mask around the env.
"""

from __future__ import annotations

import inspect

import jax
import jax.numpy as jnp
from brax.envs.base import Env, PipelineEnv, State, Wrapper

from tubedagger.envs.nav2d import Nav2D


def _base(env: Env) -> Env:
    base = env.unwrapped
    if not isinstance(base, (Nav2D, PipelineEnv)):
        raise TypeError(f"no physical state for {type(base).__name__}; supported: Nav2D and Brax PipelineEnv")
    return base


def state_sizes(env: Env) -> tuple[int, int]:
    """(position size, velocity size) of the physical state."""
    base = _base(env)
    if isinstance(base, Nav2D):
        return 2, 2
    return base.sys.q_size(), base.sys.qd_size()


def state_size(env: Env) -> int:
    """Length n of the physical state vector."""
    return sum(state_sizes(env))


def physical_parts(env: Env, pipeline_state) -> tuple[jax.Array, jax.Array]:
    """(q, qd) of a pipeline state."""
    if isinstance(_base(env), Nav2D):
        return pipeline_state[:2], pipeline_state[2:]
    return pipeline_state.q, pipeline_state.qd


def physical_state(env: Env, state: State) -> jax.Array:
    """The physical state x = concat(q, qd), shape (n,), of an env state."""
    return jnp.concatenate(physical_parts(env, state.pipeline_state))


def nominal_state(env: Env) -> jax.Array:
    """The nominal initial state, shape (n,): the centre of the reset noise."""
    base = _base(env)
    if isinstance(base, Nav2D):
        return base.nominal_state
    return jnp.concatenate([base.sys.init_q, jnp.zeros(base.sys.qd_size())]).astype(jnp.float32)


def _brax_obs(env: PipelineEnv, pipeline_state) -> jax.Array:
    # humanoid and humanoidstandup observe the actuator forces of the last
    # action; at an episode start that action is zero.
    if len(inspect.signature(env._get_obs).parameters) >= 2:
        return env._get_obs(pipeline_state, jnp.zeros(env.action_size))
    return env._get_obs(pipeline_state)


def reset_to(env: Env, x: jax.Array, key: jax.Array | None = None) -> State:
    """Start an episode of `env` from the physical state x, shape (n,).

    `key` only feeds the wrappers' own reset bookkeeping (the physics and the
    observation are fully determined by x).
    """
    from tubedagger.envs.masks import ObservationMask

    n = state_size(env)
    if x.shape != (n,):
        raise ValueError(f"physical state has shape {x.shape}; expected ({n},) = (q_size + qd_size,)")
    key = jax.random.PRNGKey(0) if key is None else key
    if isinstance(env, ObservationMask):
        inner = reset_to(env.env, x, key)
        return inner.replace(obs=env.mask_obs(inner))
    if isinstance(env, Wrapper):
        # Let the wrapper build its bookkeeping (episode step counters, ...),
        # then put the inner episode start in place.
        outer = env.reset(key)
        inner = reset_to(env.env, x, key)
        info = dict(outer.info)
        if "first_pipeline_state" in info:  # brax AutoResetWrapper
            info["first_pipeline_state"] = inner.pipeline_state
            info["first_obs"] = inner.obs
        return outer.replace(pipeline_state=inner.pipeline_state, obs=inner.obs, metrics=inner.metrics, info=info)
    if isinstance(env, Nav2D):
        return env.reset_to(x)
    q_size = env.sys.q_size()
    template = env.reset(key)
    pipeline_state = env.pipeline_init(x[:q_size], x[q_size:])
    return template.replace(pipeline_state=pipeline_state, obs=_brax_obs(env, pipeline_state))
