"""Configuration of the interactive loop: static shapes and counts vs vmappable floats.

`LoopConfig` holds everything that fixes array shapes or the traced program
(counts, sizes, flags); changing it recompiles. `HParams` holds the floats
of Algorithm 1 and of the gates; it is a pytree, so `jax.vmap` runs a grid
of them (and of seeds) as one compiled program.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


OBS_NORMALIZERS = ("expert", "demos", "none")


def _fail(message: str) -> None:
    raise ValueError(message)


@dataclasses.dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """Static configuration of one interactive-imitation run (see `make_run`)."""

    iterations: int = 10
    """Iterations of Algorithm 1; each trains the novice, evaluates it, then collects."""
    episode_length: int | None = None
    """T, steps per collection and evaluation episode; None takes `env.episode_length`."""
    collect_episodes: int = 1
    """Gated episodes collected per iteration, in parallel (Algorithm 1: one)."""
    eval_episodes: int = 8
    """E, episodes of the novice alone per evaluation, from the env's reset distribution."""
    expert_episodes: int = 4
    """Expert demonstrations that seed the dataset (ignored when `make_run` gets `demos`)."""
    buffer_capacity: int | None = None
    """Dataset capacity in (state, expert action) pairs; None fits every label the run can make."""
    label_all: bool = False
    """Label every visited state of a collection episode (classic DAgger), not only the supervised ones."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the novice MLP."""
    obs_normalizer: str = "expert"
    """Input scaling of the novice and the doubt classifier: "expert" (the expert's running
    observation statistics from its PPO training, which span the states the task visits),
    "demos" (mean/std of the demonstration states; a stable expert's demonstrations can be
    nearly constant, and their tiny std then blows small deviations up) or "none"."""
    train_steps: int = 200
    """Adam steps on the aggregated dataset per iteration."""
    batch_size: int = 256
    """Minibatch size (sampled uniformly with replacement from the dataset)."""
    learning_rate: float = 1e-3
    """Adam learning rate of the novice."""
    warm_start: bool = True
    """Continue from the previous novice each iteration; False retrains from scratch (fresh init)."""
    action_low: float = -1.0
    """Lower action bound (Brax actions live in [-1, 1]); executed actions are clipped to it."""
    action_high: float = 1.0
    """Upper action bound."""
    solved_reward: float | None = None
    """Evaluation reward that counts as solved; None takes the expert's env spec."""

    def __post_init__(self):
        for name in ("iterations", "collect_episodes", "eval_episodes", "train_steps", "batch_size"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                _fail(f"LoopConfig.{name} = {value!r}; must be an int >= 1")
        if not (isinstance(self.expert_episodes, int) and self.expert_episodes >= 0):
            _fail(f"LoopConfig.expert_episodes = {self.expert_episodes!r}; must be an int >= 0")
        for name in ("episode_length", "buffer_capacity"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and value >= 1):
                _fail(f"LoopConfig.{name} = {value!r}; must be None or an int >= 1")
        if self.obs_normalizer not in OBS_NORMALIZERS:
            _fail(f"LoopConfig.obs_normalizer = {self.obs_normalizer!r}; allowed: {', '.join(OBS_NORMALIZERS)}")
        if not self.action_low < self.action_high:
            _fail(f"LoopConfig.action_low = {self.action_low} must be < action_high = {self.action_high}")
        if not self.learning_rate > 0:
            _fail(f"LoopConfig.learning_rate = {self.learning_rate}; must be > 0")
        if not all(isinstance(h, int) and h >= 1 for h in self.hidden_sizes):
            _fail(f"LoopConfig.hidden_sizes = {self.hidden_sizes!r}; must be ints >= 1")


def _concrete(value) -> np.ndarray | None:
    """`value` as a float array, or None while JAX rebuilds the pytree from tracers or placeholders."""
    if isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None


@struct.dataclass(kw_only=True)
class HParams:
    """The vmappable floats of a run; every field is a () array, or (B,) for a grid.

    Which fields a gate reads is listed in its docstring; `gate.default_hparams()`
    gives each gate's documented defaults. Constructing with concrete values
    checks them (ValueError naming the bad value); inside jit/vmap, where
    JAX rebuilds this pytree from tracers, nothing is checked.
    """

    beta_plus: jax.Array | float = 0.8
    """β+: hand over to the expert when the doubt score exceeds it."""
    beta_minus: jax.Array | float = 0.5
    """β−: hand back to the novice when the score falls below it (β− ≤ β+)."""
    sigma: jax.Array | float = 0.1
    """σ ≥ 0: std of the Gaussian noise on executed expert actions, ã ~ N(a*, σ²I)."""
    tau_sup: jax.Array | float = 0.008
    """LazyDAgger τ_sup: 'novice deviates' means ||π̂ − π*||² > τ_sup Σ(high − low)²."""
    tau_auto: jax.Array | float = 0.25
    """LazyDAgger τ_auto: hand back when the measured discrepancy < τ_auto τ_sup Σ(high − low)²."""
    dagger_beta0: jax.Array | float = 1.0
    """DAgger: expert probability β_0 at iteration 0."""
    dagger_decay: jax.Array | float = 0.5
    """DAgger: β_i = β_0 decay^i (exponential) or max(0, β_0 − decay i) (linear)."""

    def __post_init__(self):
        values = {f.name: _concrete(getattr(self, f.name)) for f in dataclasses.fields(self)}
        if any(v is None for v in values.values()):
            return
        bp, bm = values["beta_plus"], values["beta_minus"]
        bad = np.broadcast_to(bm > bp, np.broadcast_shapes(bm.shape, bp.shape))
        if bad.any():
            i = tuple(int(j) for j in np.argwhere(bad)[0])
            _fail(f"beta_minus = {np.broadcast_to(bm, bad.shape)[i]:g} > beta_plus = "
                  f"{np.broadcast_to(bp, bad.shape)[i]:g}{list(i) if i else ''}; allowed: beta_minus <= beta_plus")
        for name, low in (("sigma", 0.0), ("tau_sup", 0.0), ("tau_auto", 0.0), ("dagger_beta0", 0.0), ("dagger_decay", 0.0)):
            v = values[name]
            if np.isnan(v).any() or (v < low).any():
                shown = v.flat[int(np.argmax(np.isnan(v) | (v < low)))]
                _fail(f"{name} = {shown:g}; allowed: {name} >= {low:g}")
        if (values["dagger_beta0"] > 1).any():
            _fail(f"dagger_beta0 = {values['dagger_beta0'].max():g}; allowed: 0 <= dagger_beta0 <= 1")

    def as_arrays(self) -> "HParams":
        """The same values as float32 arrays (what `run` traces)."""
        return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float32), self)

    @staticmethod
    def stack(items: "list[HParams]") -> "HParams":
        """Stack hyperparameter sets into one with a leading (len(items),) axis, for vmap."""
        if not items:
            _fail("HParams.stack got an empty list; pass at least one HParams")
        return jax.tree_util.tree_map(lambda *v: jnp.stack([jnp.asarray(x, jnp.float32) for x in v]), *items)
