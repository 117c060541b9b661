"""The aggregated dataset D of Algorithm 1 as a fixed-capacity pytree.

A fixed capacity keeps every shape static, so adding an episode's labels
and sampling minibatches stay inside one jitted run. Rows past `size` are
unused; rows that do not fit are dropped (and counted), never wrapped
around, so the expert demonstrations at the start are never overwritten.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass(kw_only=True)
class Buffer:
    """(state, expert action) pairs; C = capacity.

    Attributes:
      obs: (C, obs_size) observations s_t.
      action: (C, action_size) expert actions a*_t = π*(s_t).
      holdout: (C,) bool; rows kept out of novice training (the doubt
        classifier of LazyDAgger/SafeDAgger learns on them).
      size: () int32, rows in use (the first `size`).
      dropped: () int32, labels that did not fit.
    """

    obs: jax.Array
    action: jax.Array
    holdout: jax.Array
    size: jax.Array
    dropped: jax.Array

    @property
    def capacity(self) -> int:
        return self.obs.shape[0]

    def valid(self) -> jax.Array:
        """(C,) bool, rows in use."""
        return jnp.arange(self.capacity) < self.size


def buffer_init(*, capacity: int, obs_size: int, action_size: int) -> Buffer:
    """An empty buffer."""
    if capacity < 1:
        raise ValueError(f"buffer capacity = {capacity}; must be >= 1")
    return Buffer(
        obs=jnp.zeros((capacity, obs_size), jnp.float32),
        action=jnp.zeros((capacity, action_size), jnp.float32),
        holdout=jnp.zeros((capacity,), bool),
        size=jnp.zeros((), jnp.int32),
        dropped=jnp.zeros((), jnp.int32),
    )


def buffer_add(buffer: Buffer, obs: jax.Array, action: jax.Array, mask: jax.Array, holdout: jax.Array | None = None) -> Buffer:
    """Append the rows of obs (N, obs_size), action (N, action_size) where mask (N,) is true.

    Order is kept; `holdout` (N,) bool marks appended rows kept out of novice
    training (default: none).
    """
    mask = mask.astype(bool)
    holdout = jnp.zeros(mask.shape, bool) if holdout is None else holdout.astype(bool)
    position = buffer.size + jnp.cumsum(mask) - 1
    # Unmasked rows and rows past the capacity go to an out-of-range index: dropped.
    index = jnp.where(mask, position, buffer.capacity)
    added = jnp.sum(mask).astype(jnp.int32)
    new_size = jnp.minimum(buffer.size + added, buffer.capacity)
    return buffer.replace(
        obs=buffer.obs.at[index].set(obs.astype(jnp.float32), mode="drop"),
        action=buffer.action.at[index].set(action.astype(jnp.float32), mode="drop"),
        holdout=buffer.holdout.at[index].set(holdout, mode="drop"),
        size=new_size,
        dropped=buffer.dropped + (buffer.size + added - new_size),
    )


def sample_indices(buffer: Buffer, key: jax.Array, batch_size: int) -> jax.Array:
    """(batch_size,) int32 row indices, uniform over the rows in use (all 0 when empty)."""
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
