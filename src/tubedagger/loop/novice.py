"""The novice policy π̂_θ: an MLP (or a vmapped ensemble of them) fit to the dataset by MSE.

`Novice` is the static part (sizes, optimiser); `NetState` the pytree
(parameters with a leading member axis K, Adam state, observation
normaliser). With K = 1 this is the plain novice of Algorithm 1; K > 1 is
EnsembleDAgger's ensemble, whose mean acts.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from tubedagger.loop.buffer import Buffer, sample_indices


class MLP(nn.Module):
    """Dense layers with swish activations and a linear output."""

    hidden_sizes: tuple[int, ...]
    out_size: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden_sizes:
            x = nn.swish(nn.Dense(width)(x))
        return nn.Dense(self.out_size)(x)


@struct.dataclass(kw_only=True)
class NetState:
    """A trained MLP's state: the novice (or its ensemble) and the doubt classifier share this type.

    Attributes:
      params: MLP params (the novice's: every leaf with a leading (K,) member axis).
      opt_state: Adam state, same structure.
      obs_mean, obs_std: (obs_size,) input scaling, fixed for the whole run
        (so retraining from scratch sees the same inputs).
    """

    params: Any
    opt_state: Any
    obs_mean: jax.Array
    obs_std: jax.Array


NoviceState = NetState
"""The novice's NetState (params with a leading (K,) member axis)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Novice:
    """Static description of the novice: sizes, members, optimiser."""

    obs_size: int
    action_size: int
    hidden_sizes: tuple[int, ...] = (64, 64)
    members: int = 1
    """K; > 1 for an ensemble (members differ by initialisation and minibatches)."""
    learning_rate: float = 1e-3

    @property
    def network(self) -> MLP:
        return MLP(hidden_sizes=tuple(self.hidden_sizes), out_size=self.action_size)

    @property
    def optimizer(self) -> optax.GradientTransformation:
        return optax.adam(self.learning_rate)

    def init(self, key: jax.Array, *, obs_mean: jax.Array | None = None, obs_std: jax.Array | None = None) -> NoviceState:
        """Fresh parameters for K members (independent keys) and Adam state."""
        dummy = jnp.zeros((self.obs_size,), jnp.float32)
        params = jax.vmap(lambda k: self.network.init(k, dummy))(jax.random.split(key, self.members))
        mean = jnp.zeros((self.obs_size,)) if obs_mean is None else obs_mean
        std = jnp.ones((self.obs_size,)) if obs_std is None else obs_std
        return NoviceState(params=params, opt_state=jax.vmap(self.optimizer.init)(params),
                           obs_mean=jnp.asarray(mean, jnp.float32), obs_std=jnp.asarray(std, jnp.float32))

    def reinit(self, state: NoviceState, key: jax.Array) -> NoviceState:
        """Fresh parameters and optimiser, same normaliser (retraining from scratch)."""
        return self.init(key, obs_mean=state.obs_mean, obs_std=state.obs_std)

    def _member_apply(self, params, state: NoviceState, obs: jax.Array) -> jax.Array:
        return self.network.apply(params, (obs - state.obs_mean) / state.obs_std)

    def member_actions(self, state: NoviceState, obs: jax.Array) -> jax.Array:
        """Each member's action for obs (obs_size,): shape (K, action_size), unclipped."""
        return jax.vmap(lambda p: self._member_apply(p, state, obs))(state.params)

    def action(self, state: NoviceState, obs: jax.Array) -> jax.Array:
        """The novice's action (action_size,): the member mean, unclipped."""
        return jnp.mean(self.member_actions(state, obs), axis=0)

    def train(self, state: NoviceState, key: jax.Array, buffer: Buffer, *, steps: int, batch_size: int) -> tuple[NoviceState, jax.Array]:
        """`steps` Adam steps of MSE on minibatches of the non-holdout rows; returns (state, (K,) last loss).

        Each member draws its own minibatches. Without training rows the state
        is returned unchanged.
        """

        def loss_fn(params, obs, target, weight):
            pred = jax.vmap(lambda o: self._member_apply(params, state, o))(obs)
            per_row = jnp.sum((pred - target) ** 2, axis=-1)
            return jnp.sum(weight * per_row) / jnp.maximum(jnp.sum(weight), 1.0)

        def member_step(params, opt_state, step_key):
            idx = sample_indices(buffer, step_key, batch_size)
            weight = (buffer.valid()[idx] & ~buffer.holdout[idx]).astype(jnp.float32)
            loss, grads = jax.value_and_grad(loss_fn)(params, buffer.obs[idx], buffer.action[idx], weight)
            updates, opt_state = self.optimizer.update(grads, opt_state, params)
            return optax.apply_updates(params, updates), opt_state, loss

        def body(carry, step_key):
            params, opt_state = carry
            keys = jax.random.split(step_key, self.members)
            params, opt_state, loss = jax.vmap(member_step)(params, opt_state, keys)
            return (params, opt_state), loss

        (params, opt_state), losses = jax.lax.scan(body, (state.params, state.opt_state), jax.random.split(key, steps))
        has_rows = jnp.any(buffer.valid() & ~buffer.holdout)
        new = state.replace(params=params, opt_state=opt_state)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(has_rows, a, b), new, state), losses[-1]


STD_FLOOR = 1e-3
"""Smallest std an input is divided by (a constant input would divide by 0)."""


def input_scaling(choice: str, obs: jax.Array, valid: jax.Array,
                  expert_stats: tuple[Any, Any] | None = None) -> tuple[jax.Array, jax.Array]:
    """(obs_mean, obs_std), (n,) float32 each: the novice's input scaling `LoopConfig.obs_normalizer`.

    "none": (0, 1). "demos": mean and std (floored at `STD_FLOOR`) of the rows of `obs` (N, n) where `valid`
    (N,) bool, (0, 1) when no row is valid. "expert": `expert_stats` = (mean, std), std floored. The compiled
    loop, the host driver and `experiments.gate_quality`'s BC novice all scale through this one function.
    """
    n = obs.shape[-1]
    if choice == "expert":
        mean, std = expert_stats
        return jnp.asarray(mean, jnp.float32), jnp.maximum(jnp.asarray(std, jnp.float32), STD_FLOOR)
    if choice == "none":
        return jnp.zeros(n, jnp.float32), jnp.ones(n, jnp.float32)
    valid = jnp.asarray(valid, bool)[:, None]
    count = jnp.sum(valid)
    mean = jnp.sum(jnp.where(valid, obs, 0.0), 0) / jnp.maximum(count, 1)
    std = jnp.sqrt(jnp.sum(jnp.where(valid, (obs - mean) ** 2, 0.0), 0) / jnp.maximum(count, 1))
    return (jnp.where(count > 0, mean, 0.0).astype(jnp.float32),
            jnp.where(count > 0, jnp.maximum(std, STD_FLOOR), 1.0).astype(jnp.float32))


NOVICE_KEEP = ("final", "best")
"""Which novice a run keeps (`make_run(keep_novice=...)`): the last active iteration's, or the one with the best
evaluation reward (the first such iteration)."""


def novice_expert(params: Any, obs_mean: jax.Array, obs_std: jax.Array, *, metadata: dict):
    """The trained novice as an `experts.Expert`: the expert checkpoint format, so `load_expert`, `Expert.policy`
    and `tubedagger tube compute --expert` take it as they take an expert.

    Args:
      params: the novice's MLP params with a leading member axis of size 1 (`NetState.params`; an
        ensemble's mean of K > 1 members is not one MLP and is refused).
      obs_mean: (obs_size,) its input scaling's mean (the checkpoint's normalizer).
      obs_std: (obs_size,) its input scaling's std.
      metadata: at least "env" (and the expert's "backend", "obs_mask": what rebuilds its env).

    The network is stored with distribution "clipped_normal": Brax's layout
    (layers hidden_0..hidden_k, the last with 2 outputs per action: loc, then
    a zero scale half), whose deterministic action clip(loc, -1, 1) is the
    action the loop executes for the novice, clip(MLP((obs - mean) / std)).
    """
    import numpy as np
    from brax.training.acme import running_statistics, specs

    from tubedagger.experts.checkpoint import Expert, NetworkConfig

    layers = params["params"]
    names = sorted(layers, key=lambda n: int(n.split("_")[-1]))  # Dense_0, Dense_1, ...
    members = int(np.shape(layers[names[0]]["kernel"])[0])
    if members != 1:
        raise ValueError(f"the novice is an ensemble of {members} members; allowed: a single novice (members = 1): "
                         "an ensemble's mean action is not one network of the expert checkpoint format")
    kernels = [np.asarray(layers[n]["kernel"][0], np.float32) for n in names]
    biases = [np.asarray(layers[n]["bias"][0], np.float32) for n in names]
    obs_size, action_size = kernels[0].shape[0], kernels[-1].shape[1]
    # The scale half of the last layer is zero: the deterministic policy reads only loc.
    kernels[-1] = np.concatenate([kernels[-1], np.zeros_like(kernels[-1])], axis=1)
    biases[-1] = np.concatenate([biases[-1], np.zeros_like(biases[-1])])
    policy = {"params": {f"hidden_{i}": {"kernel": jnp.asarray(k), "bias": jnp.asarray(b)}
                         for i, (k, b) in enumerate(zip(kernels, biases))}}
    network = NetworkConfig(obs_size=obs_size, action_size=action_size,
                            policy_hidden_layer_sizes=tuple(int(k.shape[1]) for k in kernels[:-1]),
                            normalize_observations=True, activation="swish", distribution="clipped_normal")
    normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    normalizer = normalizer.replace(mean=jnp.asarray(obs_mean, jnp.float32), std=jnp.asarray(obs_std, jnp.float32))
    meta = {**metadata, "obs_size": obs_size, "action_size": action_size, "kind": "novice"}
    return Expert(network=network, normalizer=normalizer, policy_params=policy, metadata=meta)
