"""Observation masks for partial observability, as a Brax wrapper.

Mask names, as used in the paper's runs:

| name | observation |
|---|---|
| `q` | generalised positions of the physical state (nav2d: px, py) |
| `qd` | generalised velocities (nav2d: vx, vy) |
| `q+qd` | the whole physical state, concat(q, qd) |
| `first_half` / `second_half` | the first / last half of the env's observation (the first rounded down) |
| `odd` / `even` | observation entries with odd / even index |
| `0,3,5` | the listed observation indices |

`q`, `qd` and `q+qd` replace the env's observation by parts of the physical
state (the observation the tube of `tube_q+qd` runs is computed over); the
others select entries of the env's own observation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

from tubedagger.envs.state import observation_size, physical_parts, state_sizes

STATE_MASKS = ("q", "qd", "q+qd")
INDEX_MASKS = ("first_half", "second_half", "odd", "even")
MASK_NAMES = STATE_MASKS + INDEX_MASKS


def mask_indices(mask: str, obs_size: int) -> np.ndarray:
    """Indices into the observation kept by an index mask."""
    if mask == "first_half":
        return np.arange(obs_size // 2)
    if mask == "second_half":
        return np.arange(obs_size // 2, obs_size)
    if mask in ("odd", "even"):
        return np.arange(int(mask == "odd"), obs_size, 2)
    try:
        idx = np.array([int(i) for i in mask.split(",")], dtype=np.int32)
    except ValueError:
        raise ValueError(
            f"unknown observation mask {mask!r}; allowed: {', '.join(MASK_NAMES)} or comma-separated indices"
        ) from None
    if idx.size == 0 or idx.min() < 0 or idx.max() >= obs_size or len(set(idx.tolist())) != idx.size:
        raise ValueError(f"mask indices {mask!r} must be distinct and in [0, {obs_size - 1}]")
    return idx


def validate_mask(mask: str, env: Env) -> None:
    """Raise ValueError when `mask` is not valid for `env`."""
    if mask not in STATE_MASKS:
        mask_indices(mask, observation_size(env))


class ObservationMask(Wrapper):
    """Replace the observation by a masked one (see module docstring)."""

    def __init__(self, env: Env, mask: str):
        super().__init__(env)
        validate_mask(mask, env)
        self.mask = mask
        inner = observation_size(env)
        q, qd = state_sizes(env) if mask in STATE_MASKS else (0, 0)
        sizes = {"q": q, "qd": qd, "q+qd": q + qd}
        self._indices = None if mask in STATE_MASKS else jnp.asarray(mask_indices(mask, inner))
        self._size = sizes[mask] if mask in STATE_MASKS else int(self._indices.shape[0])

    @property
    def observation_size(self) -> int:
        return self._size

    def mask_obs(self, state: State) -> jax.Array:
        """The masked observation of an inner-env state."""
        if self._indices is not None:
            return state.obs[self._indices]
        q, qd = physical_parts(self.env, state.pipeline_state)
        return {"q": q, "qd": qd, "q+qd": jnp.concatenate([q, qd])}[self.mask]

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(obs=self.mask_obs(state))

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        return state.replace(obs=self.mask_obs(state))
