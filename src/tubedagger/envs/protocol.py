"""The env protocol: what tubes and the loop need from an environment besides `reset`/`step`.

A reach-tube starts rollouts from chosen physical states and the loop must
tell a success from a failure when an episode ends early. Every env offers
the same small set of operations through a `PhysicalEnv`:

| member | shape | meaning |
|---|---|---|
| `state_sizes()` | (nq, nv) | sizes of the generalised positions q and velocities qd |
| `physical_parts(pipeline_state)` | (nq,), (nv,) | q and qd of the env's pipeline state |
| `nominal_state()` | (nq + nv,) | the centre of the reset noise |
| `reset_to(x, key)` | State | an episode start at the physical state x |
| `success(state)` | () float | 1.0 once the episode ended by reaching its goal |

`physical_env(env)` finds the implementation for the innermost env of a
wrapper chain: the env itself when it implements the protocol (nav2d does,
and so can any user env: write these five methods), or `BraxPipelineEnv`
for every Brax `PipelineEnv` (the paper's tasks and user-defined MJCF
tasks alike). Nothing else is discovered by type.

A done that is neither a truncation (`info["truncation"]`, set by Brax's
`EpisodeWrapper`) nor a success is a failure (a crash, a fall):
`failure(env, state)`.
"""

from __future__ import annotations

import inspect
from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, PipelineEnv, State

PROTOCOL_METHODS = ("state_sizes", "physical_parts", "nominal_state", "reset_to", "success")


@runtime_checkable
class PhysicalEnv(Protocol):
    """The operations of the module docstring, for one (unwrapped) env."""

    def state_sizes(self) -> tuple[int, int]: ...

    def physical_parts(self, pipeline_state) -> tuple[jax.Array, jax.Array]: ...

    def nominal_state(self) -> jax.Array: ...

    def reset_to(self, x: jax.Array, key: jax.Array) -> State: ...

    def success(self, state: State) -> jax.Array: ...


FREE_JOINT, BALL_JOINT = 0, 1
"""MuJoCo joint types whose positions hold a unit quaternion (free: 3 + 4 entries, ball: 4)."""


def quaternion_starts(joint_types, joint_qpos_addresses) -> np.ndarray:
    """(k,) int32: where each free or ball joint's unit quaternion starts in q, from a MuJoCo model's
    `jnt_type` and `jnt_qposadr` (both (n_joints,))."""
    types, starts = np.asarray(joint_types), np.asarray(joint_qpos_addresses)
    quats = [start + 3 for start in starts[types == FREE_JOINT]] + list(starts[types == BALL_JOINT])
    return np.asarray(sorted(int(q) for q in quats), dtype=np.int32)


def normalise_quaternions(q: jax.Array, starts: np.ndarray) -> jax.Array:
    """q (nq,) with the quaternion at each of `starts` scaled to unit length (a perturbed q is otherwise no
    valid pose)."""
    for start in starts:
        part = q[start:start + 4]
        q = q.at[start:start + 4].set(part / jnp.linalg.norm(part))
    return q


class BraxPipelineEnv:
    """The protocol for a Brax `PipelineEnv`: x = (q, qd) of its pipeline state.

    `reset_to` normalises the quaternions of free and ball joints (ant's and
    humanoid's torso): a perturbed q is otherwise no valid pose. Brax tasks
    have no success signal (every early done is a fall).
    """

    def __init__(self, env: PipelineEnv):
        self.env = env
        self._quaternions = quaternion_starts(env.sys.jnt_type, env.sys.jnt_qposadr)

    def state_sizes(self) -> tuple[int, int]:
        return self.env.sys.q_size(), self.env.sys.qd_size()

    def physical_parts(self, pipeline_state) -> tuple[jax.Array, jax.Array]:
        return pipeline_state.q, pipeline_state.qd

    def nominal_state(self) -> jax.Array:
        sys = self.env.sys
        return jnp.concatenate([sys.init_q, jnp.zeros(sys.qd_size())]).astype(jnp.float32)

    def normalise_quaternions(self, q: jax.Array) -> jax.Array:
        """q (nq,) with every free/ball joint's quaternion scaled to unit length."""
        return normalise_quaternions(q, self._quaternions)

    def reset_to(self, x: jax.Array, key: jax.Array) -> State:
        nq = self.env.sys.q_size()
        template = self.env.reset(key)
        pipeline_state = self.env.pipeline_init(self.normalise_quaternions(x[:nq]), x[nq:])
        return template.replace(pipeline_state=pipeline_state, obs=self._obs(pipeline_state))

    def _obs(self, pipeline_state) -> jax.Array:
        # humanoid and humanoidstandup observe the actuator forces of the last
        # action; at an episode start that action is zero.
        if len(inspect.signature(self.env._get_obs).parameters) >= 2:
            return self.env._get_obs(pipeline_state, jnp.zeros(self.env.action_size))
        return self.env._get_obs(pipeline_state)

    def success(self, state: State) -> jax.Array:
        return jnp.zeros_like(state.done)


def physical_env(env: Env) -> PhysicalEnv:
    """The `PhysicalEnv` of an env's innermost env (see the module docstring)."""
    base = env.unwrapped
    if isinstance(base, PhysicalEnv):
        return base
    if isinstance(base, PipelineEnv):
        return BraxPipelineEnv(base)
    raise TypeError(
        f"{type(base).__name__} has no physical state: it is no Brax PipelineEnv and does not implement "
        f"tubedagger.envs.protocol.PhysicalEnv (methods {', '.join(PROTOCOL_METHODS)})")


def failure(env: Env, state: State) -> jax.Array:
    """1.0 where a done state is a failure: not a truncation and not a success (shape of state.done)."""
    truncation = state.info.get("truncation", jnp.zeros_like(state.done))
    return state.done * (1.0 - truncation) * (1.0 - physical_env(env).success(state))
