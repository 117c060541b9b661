"""Gates: who acts at each step. Every algorithm is the same loop with a different gate.

A gate is a small component in the style of Optax's transformations:

    state = gate.init(key, spec=spec, buffer=buffer, obs_mean=m, obs_std=s)  # before the first iteration
    score = gate.score(state, ctx, hparams, spec=spec)         # per step: GateScore(enter, leave)
    enter_thr, leave_thr = gate.thresholds(hparams)            # fed to `mode_step`
    state = gate.update(state, key, buffer=..., novice_fn=..., hparams=..., spec=...)  # per iteration

`score` and `thresholds` are pure and jittable; the loop hands both to
`hysteresis.mode_step`, so a host-side Python loop can drive a gate step by
step the same way. Bigger scores mean more doubt.

| gate | enter score (vs threshold) | leave score (vs threshold) |
|---|---|---|
| TubeGate | ||A_s (x − c_s)|| / r_s  (β+) | same (β−) |
| LazyGate | classifier P(deviate)  (β+) | ||π̂ − π*||² / (τ_sup Σ(high − low)²)  (τ_auto) |
| SafeGate | classifier P(deviate)  (β+) | none: hands back after every step |
| EnsembleGate | member spread and/or ||mean − π*||  (β+) | same (β−) |
| DistanceGate | ||π̂ − π*||₂  (β+) | same (β−) |
| DAggerGate | 1 with probability β_i, else 0  (0.5) | none |
| BCGate | never | never |
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from tubedagger.loop.buffer import Buffer
from tubedagger.loop.config import HParams
from tubedagger.loop.doubt import DoubtClassifier, DoubtState
from tubedagger.tube.tube import Tube, ratio

INF = float("inf")


@dataclasses.dataclass(frozen=True, kw_only=True)
class LoopSpec:
    """What a gate needs to know about the env (static)."""

    obs_size: int
    action_size: int
    action_low: float = -1.0
    action_high: float = 1.0

    @property
    def action_range_sq(self) -> float:
        """Σ_i (high_i − low_i)², the squared diagonal of the action box."""
        return self.action_size * (self.action_high - self.action_low) ** 2


@struct.dataclass(kw_only=True)
class StepContext:
    """Everything a gate may look at in one step (one env, unbatched).

    Attributes:
      step: () int32, step within the episode (0-based).
      iteration: () int32, iteration of the loop.
      obs: (obs_size,) observation s_t.
      novice_action: (action_size,) the novice's proposal π̂(s_t), clipped to the bounds.
      member_actions: (K, action_size) each ensemble member's proposal (K = 1 without ensemble).
      expert_action: (action_size,) π*(s_t) (gates that use it outside
        supervised steps are oracles: DistanceGate, EnsembleGate's distance).
      key: a PRNG key for gates that draw (DAgger).
    """

    step: jax.Array
    iteration: jax.Array
    obs: jax.Array
    novice_action: jax.Array
    member_actions: jax.Array
    expert_action: jax.Array
    key: jax.Array


@struct.dataclass(kw_only=True)
class GateScore:
    """Doubt scores of one step: `enter` decides the take-over, `leave` the hand-back (both ())."""

    enter: jax.Array
    leave: jax.Array


@struct.dataclass
class NoState:
    """State of a gate that keeps none."""


NoviceFn = Callable[[jax.Array], jax.Array]
"""The current novice, obs (obs_size,) -> clipped action (action_size,)."""


class Gate:
    """Base of the gates: the defaults of a stateless gate (see the module docstring)."""

    name: ClassVar[str] = "gate"
    members: int = 1
    """Novice ensemble size K the gate needs."""
    holdout_fraction: float = 0.0
    """Fraction of new dataset rows kept out of novice training (for the doubt classifier)."""
    interactive: bool = True
    """False: the expert never acts during collection (behavioural cloning)."""

    def check(self, spec: LoopSpec) -> None:
        """Raise ValueError when the gate cannot work with these sizes."""

    def default_hparams(self, **overrides) -> HParams:
        """HParams with this gate's documented defaults, updated by `overrides`."""
        return HParams(**overrides)

    def init(self, key: jax.Array, *, spec: LoopSpec, buffer: Buffer, obs_mean: jax.Array,
             obs_std: jax.Array) -> Any:
        """Gate state before the first iteration; obs_mean, obs_std (obs_size,) are the loop's input scaling."""
        return NoState()

    def score(self, state, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        raise NotImplementedError

    def thresholds(self, hparams: HParams) -> tuple[jax.Array, jax.Array]:
        """(enter threshold, leave threshold): Algorithm 1's (β+, β−) by default."""
        return hparams.beta_plus, hparams.beta_minus

    def update(self, state, key: jax.Array, *, buffer: Buffer, novice_fn: NoviceFn, hparams: HParams,
               spec: LoopSpec) -> Any:
        return state


def step_aligner(tube: Tube, step: jax.Array, x: jax.Array) -> jax.Array:
    """The paper's time alignment: compare with the slice of the episode step."""
    return step


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeGate(Gate):
    """TubeDAgger: doubt = ||A_s (x_t − c_s)||₂ / r_s, the state's tube ratio (1 on the boundary).

    x_t is the observation when the tube has the observation's dimension, or
    concat(observation, the novice's proposed action) for a tube built with
    actions. The slice s comes from `aligner(tube, step, x)` (default: the
    episode step); past the horizon the tube's own `horizon_rule` applies
    ("hold": last slice, "outside": ratio +inf, the expert takes over).
    Reads hparams beta_plus, beta_minus; defaults (β−, β+) = (0.5, 0.8),
    a row of the paper's threshold tables.
    """

    name: ClassVar[str] = "tube"
    tube: Tube
    aligner: Callable[[Tube, jax.Array, jax.Array], jax.Array] = step_aligner

    def check(self, spec: LoopSpec) -> None:
        allowed = (spec.obs_size, spec.obs_size + spec.action_size)
        if self.tube.dim not in allowed:
            raise ValueError(
                f"tube dimension {self.tube.dim} matches neither the observation size {spec.obs_size} "
                f"nor observation + action size {allowed[1]}; allowed: {allowed[0]} or {allowed[1]}")

    def default_hparams(self, **overrides) -> HParams:
        return HParams(**{"beta_minus": 0.5, "beta_plus": 0.8, **overrides})

    def with_action(self, spec: LoopSpec) -> bool:
        """Whether the tube lives in observation + action space."""
        return self.tube.dim == spec.obs_size + spec.action_size

    def score(self, state, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        x = jnp.concatenate([ctx.obs, ctx.novice_action]) if self.with_action(spec) else ctx.obs
        g = ratio(self.tube, self.aligner(self.tube, ctx.step, x), x)
        return GateScore(enter=g, leave=g)


def discrepancy(novice_action: jax.Array, expert_action: jax.Array) -> jax.Array:
    """||π̂(s) − π*(s)||₂², shape (...) for actions (..., action_size)."""
    return jnp.sum((novice_action - expert_action) ** 2, axis=-1)


@dataclasses.dataclass(frozen=True, kw_only=True)
class LazyGate(Gate):
    """LazyDAgger (Hoque et al. 2021): a doubt classifier with hysteresis on the measured discrepancy.

    The classifier (an MLP, BCE) predicts whether the novice deviates:
    ||π̂(s) − π*(s)||² > β_H with β_H = τ_sup Σ(high − low)². The expert
    takes over when P(deviate) > β+ and hands back once the measured
    discrepancy (known while supervising) falls below τ_auto β_H, which can
    happen on the take-over step itself. Noise injection is the loop's σ.

    The classifier trains after each novice update, on the dataset rows held
    out of novice training (`holdout_fraction`, as SafeDAgger trains its
    safety policy on data the policy did not fit: on the policy's own
    training rows nearly every label would be "no deviation"), with labels
    from the freshly trained novice.

    Reads hparams beta_plus, tau_sup, tau_auto (beta_minus is unused).
    Defaults: β+ = 0.5 (the classifier's decision boundary) and the
    reference values τ_sup = 0.008, τ_auto = 0.25 of Hoque et al., "LazyDAgger:
    Reducing Context Switching in Interactive Imitation Learning", IEEE CASE
    2021 (their β_H and β_R = τ_auto β_H).
    """

    name: ClassVar[str] = "lazy"
    hidden_sizes: tuple[int, ...] = (64, 64)
    train_steps: int = 200
    batch_size: int = 256
    learning_rate: float = 1e-3
    holdout_fraction: float = 0.2

    def __post_init__(self):
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(f"holdout_fraction = {self.holdout_fraction}; allowed: 0 < holdout_fraction < 1")

    def default_hparams(self, **overrides) -> HParams:
        return HParams(**{"beta_minus": 0.5, "beta_plus": 0.5, "tau_sup": 0.008, "tau_auto": 0.25, **overrides})

    def classifier(self, spec: LoopSpec) -> DoubtClassifier:
        return DoubtClassifier(obs_size=spec.obs_size, hidden_sizes=self.hidden_sizes, learning_rate=self.learning_rate)

    def init(self, key: jax.Array, *, spec: LoopSpec, buffer: Buffer, obs_mean: jax.Array,
             obs_std: jax.Array) -> DoubtState:
        return self.classifier(spec).init(key, obs_mean=obs_mean, obs_std=obs_std)

    def deviation_threshold(self, hparams: HParams, spec: LoopSpec) -> jax.Array:
        """β_H = τ_sup Σ(high − low)²."""
        return hparams.tau_sup * spec.action_range_sq

    def score(self, state: DoubtState, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        prob = self.classifier(spec).prob(state, ctx.obs)
        measured = discrepancy(ctx.novice_action, ctx.expert_action) / self.deviation_threshold(hparams, spec)
        return GateScore(enter=prob, leave=measured)

    def thresholds(self, hparams: HParams) -> tuple[jax.Array, jax.Array]:
        return hparams.beta_plus, hparams.tau_auto

    def update(self, state: DoubtState, key: jax.Array, *, buffer: Buffer, novice_fn: NoviceFn,
               hparams: HParams, spec: LoopSpec) -> DoubtState:
        label = discrepancy(jax.vmap(novice_fn)(buffer.obs), buffer.action) > self.deviation_threshold(hparams, spec)
        weight = (buffer.valid() & buffer.holdout).astype(jnp.float32)
        state, _ = self.classifier(spec).train(state, key, buffer.obs, label, weight,
                                               steps=self.train_steps, batch_size=self.batch_size)
        return state


@dataclasses.dataclass(frozen=True, kw_only=True)
class SafeGate(LazyGate):
    """SafeDAgger (Zhang & Cho 2017): LazyGate's classifier with one threshold and no hysteresis.

    The expert acts exactly on the steps with P(deviate) > β+ (default 0.5).
    Reads hparams beta_plus and tau_sup (the deviation label, as LazyGate).
    """

    name: ClassVar[str] = "safe"

    def score(self, state: DoubtState, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        prob = self.classifier(spec).prob(state, ctx.obs)
        return GateScore(enter=prob, leave=prob)

    def thresholds(self, hparams: HParams) -> tuple[jax.Array, jax.Array]:
        # A leave threshold of +inf hands back after every step: the mode has no memory.
        return hparams.beta_plus, jnp.asarray(INF, jnp.float32)


ENSEMBLE_DOUBTS = ("both", "spread", "distance")


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnsembleGate(Gate):
    """EnsembleDAgger (Menda et al. 2019): K novices, their mean acts; doubt from their disagreement.

    spread = sqrt(Σ_i Var_k(π̂_k(s)_i)), the RMS distance of the members from
    their mean (the square root of the summed member variance, so it is in
    action units); distance = ||mean − π*(s)||₂ (an oracle, as in Menda et
    al., where the expert is always queried). `doubt` = "spread",
    "distance" or "both" (the larger of the two: Menda's rule "novice acts
    iff distance ≤ τ and variance ≤ χ" with τ = β and χ = β²).
    Reads hparams beta_plus, beta_minus; defaults (β−, β+) = (0.1, 0.5).
    """

    name: ClassVar[str] = "ensemble"
    members: int = 5
    doubt: str = "both"

    def __post_init__(self):
        if self.doubt not in ENSEMBLE_DOUBTS:
            raise ValueError(f"ensemble doubt {self.doubt!r}; allowed: {', '.join(ENSEMBLE_DOUBTS)}")
        if not (isinstance(self.members, int) and self.members >= 2):
            raise ValueError(f"ensemble members = {self.members!r}; allowed: an int >= 2")

    def default_hparams(self, **overrides) -> HParams:
        return HParams(**{"beta_minus": 0.1, "beta_plus": 0.5, **overrides})

    def score(self, state, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        spread = jnp.sqrt(jnp.sum(jnp.var(ctx.member_actions, axis=0)))
        distance = jnp.sqrt(discrepancy(ctx.novice_action, ctx.expert_action))
        g = {"spread": spread, "distance": distance, "both": jnp.maximum(spread, distance)}[self.doubt]
        return GateScore(enter=g, leave=g)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DistanceGate(Gate):
    """The oracle: doubt = the true ||π̂(s) − π*(s)||₂ (the paper's "distance expert" sweep).

    Reads hparams beta_plus, beta_minus; defaults (β−, β+) = (0.1, 0.5), a
    row of the paper's LazyDAgger threshold table.
    """

    name: ClassVar[str] = "distance"

    def default_hparams(self, **overrides) -> HParams:
        return HParams(**{"beta_minus": 0.1, "beta_plus": 0.5, **overrides})

    def score(self, state, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        g = jnp.sqrt(discrepancy(ctx.novice_action, ctx.expert_action))
        return GateScore(enter=g, leave=g)


DAGGER_SCHEDULES = ("exponential", "linear")


@dataclasses.dataclass(frozen=True, kw_only=True)
class DAggerGate(Gate):
    """DAgger (Ross et al. 2011): the expert acts with probability β_i at every step of iteration i.

    β_i = β_0 decay^i ("exponential", Ross et al.'s β_i = p^(i−1) with
    β_0 = 1) or max(0, β_0 − decay i) ("linear"). Classic DAgger labels
    every visited state: run it with `LoopConfig(label_all=True)`.
    Reads hparams dagger_beta0, dagger_decay.
    """

    name: ClassVar[str] = "dagger"
    schedule: str = "exponential"

    def __post_init__(self):
        if self.schedule not in DAGGER_SCHEDULES:
            raise ValueError(f"dagger schedule {self.schedule!r}; allowed: {', '.join(DAGGER_SCHEDULES)}")

    def beta(self, hparams: HParams, iteration: jax.Array) -> jax.Array:
        """β_i, shape ()."""
        i = jnp.asarray(iteration, jnp.float32)
        if self.schedule == "exponential":
            return hparams.dagger_beta0 * hparams.dagger_decay ** i
        return jnp.maximum(hparams.dagger_beta0 - hparams.dagger_decay * i, 0.0)

    def score(self, state, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        g = (jax.random.uniform(ctx.key) < self.beta(hparams, ctx.iteration)).astype(jnp.float32)
        return GateScore(enter=g, leave=g)

    def thresholds(self, hparams: HParams) -> tuple[jax.Array, jax.Array]:
        return jnp.asarray(0.5, jnp.float32), jnp.asarray(INF, jnp.float32)


@dataclasses.dataclass(frozen=True, kw_only=True)
class BCGate(Gate):
    """Behavioural cloning: the expert never acts; the novice learns from the expert demonstrations only.

    Collection episodes still run (the novice alone) to report collect/*
    metrics; they add no labels. Needs a non-empty demonstration set.
    """

    name: ClassVar[str] = "bc"
    interactive: ClassVar[bool] = False

    def score(self, state, ctx: StepContext, hparams: HParams, *, spec: LoopSpec) -> GateScore:
        never = jnp.asarray(-INF, jnp.float32)
        return GateScore(enter=never, leave=never)

    def thresholds(self, hparams: HParams) -> tuple[jax.Array, jax.Array]:
        return jnp.asarray(INF, jnp.float32), jnp.asarray(INF, jnp.float32)


GATES: dict[str, type[Gate]] = {
    g.name: g for g in (TubeGate, LazyGate, SafeGate, EnsembleGate, DistanceGate, DAggerGate, BCGate)
}
"""Gate classes by name (TubeGate needs a tube: `GATES["tube"](tube=tube)`)."""
