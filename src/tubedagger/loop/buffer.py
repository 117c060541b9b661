"""The aggregated dataset D of Algorithm 1 as a fixed-capacity pytree.

A fixed capacity keeps every shape static, so adding an episode's labels
and sampling minibatches stay inside one jitted run. Rows past `size` are
unused; rows that do not fit are dropped (and counted), never wrapped
around, so the expert demonstrations at the start are never overwritten.

Each row also records where it came from (`ROW_INFO`): who acted at the
step, the iteration (0: the demonstrations), the episode within it, the
step within the episode and the step's reward. Training reads none of them;
they make the dataset the expert paid for exportable
(`experiments.datasets`, `tubedagger export`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

ROW_INFO = {"expert_acted": jnp.bool_, "iteration": jnp.int32, "episode": jnp.int32, "step": jnp.int32,
            "reward": jnp.float32}
"""What each row records besides (obs, action, holdout), with its dtype (see `Buffer`); `buffer_add` fills the
ones it is given and zeros the rest."""


@struct.dataclass(kw_only=True)
class Buffer:
    """(state, expert action) pairs; C = capacity.

    Attributes:
      obs: (C, obs_size) observations s_t.
      action: (C, action_size) expert actions a*_t = π*(s_t).
      holdout: (C,) bool; rows kept out of novice training (the doubt
        classifier of LazyDAgger/SafeDAgger learns on them).
      expert_acted: (C,) bool; the expert acted at the row's step (its noisy
        action was executed). False where the novice acted and the expert was
        only asked for the label (DAgger's label-all).
      iteration: (C,) int32; 0 for the demonstrations that seeded D, i + 1
        for the labels collected in the loop's iteration i (the metrics'
        `iteration` column); -1 where unknown (rows restored from a host
        progress file written before rows recorded their origin), as are
        their episode and step.
      episode: (C,) int32; the episode's index within its iteration (the
        demonstrations': the expert episode's).
      step: (C,) int32; the step t within the episode.
      reward: (C,) float32; the env's reward of the step (NaN where it is
        unknown: recorded demonstrations without rewards).
      size: () int32, rows in use (the first `size`).
      dropped: () int32, labels that did not fit.
    """

    obs: jax.Array
    action: jax.Array
    holdout: jax.Array
    expert_acted: jax.Array
    iteration: jax.Array
    episode: jax.Array
    step: jax.Array
    reward: jax.Array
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
        **{name: jnp.zeros((capacity,), dtype) for name, dtype in ROW_INFO.items()},
        size=jnp.zeros((), jnp.int32),
        dropped=jnp.zeros((), jnp.int32),
    )


def buffer_add(buffer: Buffer, obs: jax.Array, action: jax.Array, mask: jax.Array, holdout: jax.Array | None = None,
               **info: jax.Array) -> Buffer:
    """Append the rows of obs (N, obs_size), action (N, action_size) where mask (N,) is true.

    Order is kept; `holdout` (N,) bool marks appended rows kept out of novice
    training (default: none); `info` gives any of `ROW_INFO`'s fields, each
    (N,) or a scalar for every row (the others are 0).
    """
    unknown = sorted(set(info) - set(ROW_INFO))
    if unknown:
        raise TypeError(f"buffer_add got {', '.join(unknown)}; allowed row fields: {', '.join(ROW_INFO)}")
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
        **{name: getattr(buffer, name).at[index].set(jnp.broadcast_to(jnp.asarray(info[name], dtype), mask.shape),
                                                     mode="drop")
           for name, dtype in ROW_INFO.items() if name in info},
        size=new_size,
        dropped=buffer.dropped + (buffer.size + added - new_size),
    )


def sample_indices(buffer: Buffer, key: jax.Array, batch_size: int) -> jax.Array:
    """(batch_size,) int32 row indices, uniform over the rows in use (all 0 when empty)."""
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))


def buffer_rows(buffer: Buffer) -> dict[str, np.ndarray]:
    """The rows in use of one (unbatched) buffer as numpy: {"obs": (size, obs_size) float32, "action": (size,
    action_size) float32, "holdout": (size,) bool, every `ROW_INFO` field (size,), "dropped": () int32}."""
    buffer = jax.device_get(buffer)
    size = int(buffer.size)
    rows = {name: np.asarray(getattr(buffer, name))[:size] for name in ("obs", "action", "holdout", *ROW_INFO)}
    return {**rows, "dropped": np.asarray(buffer.dropped, np.int32)}
