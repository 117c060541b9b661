"""The doubt (safety) classifier of SafeDAgger and LazyDAgger.

An MLP f(s) -> logit, trained with binary cross-entropy to predict whether
the novice deviates from the expert at s; P(deviate) = sigmoid(f(s)).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from tubedagger.loop.novice import MLP, NetState


DoubtState = NetState
"""The classifier's parameters, Adam state and input normaliser (a `NetState`)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class DoubtClassifier:
    """Static description of the classifier."""

    obs_size: int
    hidden_sizes: tuple[int, ...] = (64, 64)
    learning_rate: float = 1e-3

    @property
    def network(self) -> MLP:
        return MLP(hidden_sizes=tuple(self.hidden_sizes), out_size=1)

    @property
    def optimizer(self) -> optax.GradientTransformation:
        return optax.adam(self.learning_rate)

    def init(self, key: jax.Array, *, obs_mean: jax.Array | None = None, obs_std: jax.Array | None = None) -> DoubtState:
        params = self.network.init(key, jnp.zeros((self.obs_size,), jnp.float32))
        mean = jnp.zeros((self.obs_size,)) if obs_mean is None else obs_mean
        std = jnp.ones((self.obs_size,)) if obs_std is None else obs_std
        return DoubtState(params=params, opt_state=self.optimizer.init(params),
                          obs_mean=jnp.asarray(mean, jnp.float32), obs_std=jnp.asarray(std, jnp.float32))

    def _logit(self, params, state: DoubtState, obs: jax.Array) -> jax.Array:
        return self.network.apply(params, (obs - state.obs_mean) / state.obs_std)[..., 0]

    def prob(self, state: DoubtState, obs: jax.Array) -> jax.Array:
        """P(novice deviates) for obs (obs_size,) or (N, obs_size): shape () or (N,)."""
        return jax.nn.sigmoid(self._logit(state.params, state, obs))

    def train(self, state: DoubtState, key: jax.Array, obs: jax.Array, label: jax.Array, weight: jax.Array,
              *, steps: int, batch_size: int) -> tuple[DoubtState, jax.Array]:
        """`steps` Adam steps of weighted BCE; returns (state, last loss ()).

        obs (N, obs_size), label (N,) in {0, 1}, weight (N,) >= 0: minibatches
        are drawn with probability proportional to weight (rows with weight 0,
        e.g. unused buffer rows, are never drawn). All-zero weights leave the
        parameters unchanged.
        """
        total = jnp.sum(weight)
        # Inverse-CDF sampling: O(batch log N) per step, where jax.random.categorical
        # would draw batch x N Gumbel numbers.
        cdf = jnp.cumsum(weight)

        def loss_fn(params, x, y):
            return jnp.mean(optax.sigmoid_binary_cross_entropy(self._logit(params, state, x), y))

        def body(carry, step_key):
            params, opt_state = carry
            u = jax.random.uniform(step_key, (batch_size,)) * total
            idx = jnp.minimum(jnp.searchsorted(cdf, u, side="right"), obs.shape[0] - 1)
            loss, grads = jax.value_and_grad(loss_fn)(params, obs[idx], label[idx].astype(jnp.float32))
            updates, opt_state = self.optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(body, (state.params, state.opt_state), jax.random.split(key, steps))
        new = state.replace(params=params, opt_state=opt_state)
        return _select(total > 0, new, state), losses[-1]


def _select(pred: jax.Array, on_true, on_false):
    """Pytree-wise jnp.where with a scalar predicate."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)
