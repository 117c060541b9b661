"""Gates: who acts at each step. Every algorithm is the same loop with a different gate.

A gate is a small component in the style of Optax's transformations. It
owns its traced parameters (a `Params` pytree: vmappable floats such as
β±), its static options (the gate dataclass's own fields: sizes, schedules,
variants), a per-iteration state (a doubt classifier) and an optional
per-step state carried through an episode (an aligner's):

    params = gate.params(beta_plus=0.9)                          # validated; defaults for the rest
    state = gate.init(key, spec=spec, buffer=buffer, obs_mean=m, obs_std=s)   # before the first iteration
    step_state = gate.init_step()                                # at each episode start
    score, step_state = gate.score(params, state, step_state, ctx, spec=spec)  # per step: GateScore(enter, leave)
    enter_thr, leave_thr = gate.thresholds(params)               # fed to `hysteresis.mode_step`
    state = gate.update(params, state, key, buffer=..., novice_fn=..., spec=..., member_actions=...)  # before episodes
    state = gate.observe(params, state, key, episodes=..., collect=..., buffer=..., spec=...)  # after them
    gate.diagnostics(params, state)                              # {name: ()}: metrics "diagnostics/<name>"

`score` and `thresholds` are pure and jittable; the loop's step function
(`loop.step`) hands both to `hysteresis.mode_step`, so a host-side driver
steps a gate the same way. Bigger scores mean more doubt.

| gate | params | enter score (vs threshold) | leave score (vs threshold) |
|---|---|---|---|
| TubeGate | β−, β+ | ||A_s (x − c_s)|| / r_s  (β+) | same (β−) |
| LazyGate | β+, τ_sup, τ_auto | classifier P(deviate)  (β+) | ||π̂ − π*||² / (τ_sup Σ(high − low)²)  (τ_auto) |
| SafeGate | β+, τ_sup | classifier P(deviate)  (β+) | none: hands back after every step |
| LazyDistanceGate | β−, β+, p_take_over | classifier P(||π̂ − π*||₂ > β+)  (p_take_over) | ||π̂ − π*||₂  (β−) |
| EnsembleGate | τ, χ | max(||mean − π*|| / τ, Σ Var_k / χ)  (1) | none: checked afresh every step |
| EnsembleHysteresisGate | β−, β+ | member spread and/or ||mean − π*||  (β+) | same (β−) |
| DistanceGate | β−, β+ | ||π̂ − π*||₂  (β+) | same (β−) |
| HGGate (`loop.hg`) | β−, β+ | a host expert's flag: +∞ up, −∞ down; no flag (the compiled loop, an action alone): ||π̂ − π*||₂  (β+) | flagged: −∞, the next step's flag decides; else ||π̂ − π*||₂  (β−) |
| ThriftyGate (`loop.thrifty`) | α_h | c = max(ν / δ_h, 1 + β_h − Q(s, π̂))  (1; "track": c against its (1 − α_t) quantile over the reference states) | max(||π̂ − π*||² / δ_r, 1 + β_r − Q(s, π̂))  (1) |
| DAggerGate | β_0, step, decay | 1 with probability β_i, else 0  (0.5) | none |
| BCGate | none | never | never |

HG-DAgger's and ThriftyDAgger's gates live in their own modules (`loop.hg`, `loop.thrifty`); ThriftyDAgger's
δ_h, β_h, β_r, δ_r are refitted from data for the target rate α_h after each retraining.

A gate whose score reads π*(s) on steps where the expert does not act is
an oracle (`gate.oracle`): it needs the expert queried at every step.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from tubedagger.loop.buffer import Buffer
from tubedagger.loop.doubt import DoubtClassifier, DoubtState
from tubedagger.loop.params import INF, EmptyParams, Params
from tubedagger.tube.align import StepAligner, make_aligner
from tubedagger.tube.tube import Tube, ratio, validate_tube


@dataclasses.dataclass(frozen=True, kw_only=True)
class LoopSpec:
    """What a gate needs to know about the env (static)."""

    obs_size: int
    action_size: int
    action_low: float = -1.0
    action_high: float = 1.0
    state_size: int | None = None
    """n of the env's physical state (q, qd) that `StepContext.state` carries, or None where the driver has
    none (the host driver without a state function: Gymnasium envs expose no physical state)."""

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
      state: (state_size,) the env's physical state (q, qd), for gates that ask for it (`Gate.needs_state`:
        a tube over the state); None otherwise.
      expert_take_over: () float32, the expert's own request (host experts answering
        `host.callable_expert.Intervention`): 1 take over / keep acting, 0 hand back, NaN where it gave none; None in
        drivers whose expert never flags (the compiled loop). HG-DAgger's gate reads it.
      autonomous: () bool, the novice is in control as this step starts in a gated (collection) episode: the
        step's take-over test decides (set by `loop.step.decide`; None outside it). ThriftyDAgger's rate
        tracking reads it.
      expert_acted_before: () bool, the expert acted at the step before (a take-over now continues its
        control, no new context switch; set by `loop.step.decide`; None outside it).
    """

    step: jax.Array
    iteration: jax.Array
    obs: jax.Array
    novice_action: jax.Array
    member_actions: jax.Array
    expert_action: jax.Array
    key: jax.Array
    state: jax.Array | None = None
    expert_take_over: jax.Array | None = None
    autonomous: jax.Array | None = None
    expert_acted_before: jax.Array | None = None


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


@struct.dataclass(kw_only=True)
class HysteresisParams(Params):
    """(β−, β+) of a gate whose one score is compared with both (Algorithm 1's hysteresis)."""

    RANGES: ClassVar = {"beta_minus": (0.0, INF), "beta_plus": (0.0, INF)}
    ORDERED: ClassVar = (("beta_minus", "beta_plus"),)
    beta_minus: jax.Array | float = 0.5
    """β−: hand back to the novice when the score falls below it (β− ≤ β+)."""
    beta_plus: jax.Array | float = 0.8
    """β+: hand over to the expert when the score exceeds it."""


class Gate:
    """Base of the gates: the defaults of a stateless gate (see the module docstring).

    Subclasses are frozen keyword-only dataclasses: their fields are the
    gate's static options. `Params` is the type of their traced parameters.
    """

    name: ClassVar[str] = "gate"
    Params: ClassVar[type] = EmptyParams
    members: int = 1
    """Novice ensemble size K the gate needs."""
    holdout_fraction: float = 0.0
    """Fraction of new dataset rows kept out of novice training (for the doubt classifier)."""
    interactive: ClassVar[bool] = True
    """False: the expert never acts during collection (behavioural cloning)."""

    @property
    def oracle(self) -> bool:
        """Whether `score` reads π*(s) on steps where the expert does not act (an always-queried expert)."""
        return False

    @property
    def needs_state(self) -> bool:
        """Whether `score` reads the env's physical state (`StepContext.state`; a tube over the state)."""
        return False

    @classmethod
    def params(cls, **values) -> Any:
        """This gate's `Params` with its documented defaults, updated by `values` (validated)."""
        allowed = cls.Params.field_names()
        unknown = sorted(set(values) - set(allowed))
        if unknown:
            raise ValueError(f"algorithm {cls.name!r} has no parameter {unknown[0]!r}; allowed: "
                             f"{', '.join(allowed) if allowed else 'none'}")
        for name, value in values.items():  # a string or a bool from a file would fail deep inside, unnamed
            if isinstance(value, (str, bytes, bool)) or value is None:
                raise ValueError(f"[params.{cls.name}] {name} = {value!r}; allowed: a real number (a parameter "
                                 f"of algorithm {cls.name!r})")
        return cls.Params(**values)

    def check(self, spec: LoopSpec) -> None:
        """Raise ValueError when the gate cannot work with these sizes."""

    def init(self, key: jax.Array, *, spec: LoopSpec, buffer: Buffer, obs_mean: jax.Array,
             obs_std: jax.Array) -> Any:
        """Gate state before the first iteration; obs_mean, obs_std (obs_size,) are the loop's input scaling."""
        return NoState()

    def init_step(self) -> Any:
        """Per-step state at an episode start (carried through the episode's steps)."""
        return NoState()

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec) -> tuple[GateScore, Any]:
        """(GateScore of this step, next per-step state)."""
        raise NotImplementedError

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        """(enter threshold, leave threshold): Algorithm 1's (β+, β−) by default."""
        return params.beta_plus, params.beta_minus

    def update(self, params, state, key: jax.Array, *, buffer: Buffer, novice_fn: NoviceFn, spec: LoopSpec,
               member_actions: Callable[[jax.Array], jax.Array]) -> Any:
        """Gate state for this iteration's episodes, after the novice was trained on `buffer`: `novice_fn`
        its clipped action, `member_actions(obs) -> (K, action_size)` its members' actions."""
        return state

    def observe(self, params, state, key: jax.Array, *, episodes: Any, collect: jax.Array, buffer: Buffer,
                spec: LoopSpec, member_actions: Callable[[jax.Array], jax.Array]) -> Any:
        """Gate state after this iteration's episodes: a gate may learn from what they met (a risk or value
        estimate of the rollouts).

        `episodes` is a `loop.step.StepRecord` with a leading (B, T) shape: obs, expert_action (the label;
        in the host driver NaN where the expert was not asked), reward, alive (1 while the episode runs),
        expert_acts, switched, failed (1 at a failing end), score; `collect` (B,) bool marks the gated
        episodes (the rest evaluate the novice alone); `buffer` is the dataset with this iteration's labels;
        `member_actions(obs (obs_size,)) -> (K, action_size)` is the novice that acted in these episodes.
        Both drivers call it (`loop.core.IterationCore.add_episodes`).
        """
        return state

    def diagnostics(self, params, state) -> dict[str, jax.Array]:
        """Named () numbers of the gate's state after an iteration: metrics `diagnostics/<name>` of every
        iteration in both drivers, the results store and the report's table of diagnostics."""
        return {}


@struct.dataclass(kw_only=True)
class TubeParams(HysteresisParams):
    """TubeDAgger's (β−, β+) on the tube ratio; default (0.5, 0.8), a row of the paper's threshold tables."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeGate(Gate):
    """TubeDAgger: doubt = ||A_s (x_t − c_s)||₂ / r_s, the state's tube ratio (1 on the boundary).

    x_t is what the tube is over (`Tube.coordinates`): the observation,
    concat(observation, the novice's proposed action), or the env's physical
    state (q, qd) (`StepContext.state`). A tube that records no coordinates
    is taken as observation or observation + action by its dimension. A
    tube over another space than the driver can give (a state tube in a
    driver without physical states, a dimension that does not match) is
    refused by `check`. The slice s comes from the aligner (default: the episode step,
    `tube.align.StepAligner`), whose state is the gate's per-step state;
    past the horizon the tube's own `horizon_rule` applies ("hold": last
    slice, "outside": ratio +inf, the expert takes over). `aligner` takes
    an aligner object, a registered name ("step", "window", "filter") or a
    table {"name": ..., parameters} (what a sweep file can spell; see
    `tube.align.make_aligner`).
    """

    name: ClassVar[str] = "tube"
    Params: ClassVar[type] = TubeParams
    tube: Tube
    aligner: Any = StepAligner()

    def __post_init__(self):
        validate_tube(self.tube)  # finite, positive radii, SPD metrics: ValueError naming the slice
        object.__setattr__(self, "aligner", make_aligner(self.aligner))  # unknown names: ValueError listing them

    @property
    def needs_state(self) -> bool:
        return self.tube.coordinates == "state"

    def check(self, spec: LoopSpec) -> None:
        coordinates = self.tube.coordinates
        if coordinates is None:
            allowed = (spec.obs_size, spec.obs_size + spec.action_size)
            if self.tube.dim not in allowed:
                raise ValueError(
                    f"tube dimension {self.tube.dim} matches neither the observation size {spec.obs_size} "
                    f"nor observation + action size {allowed[1]}; allowed: {allowed[0]} or {allowed[1]}")
            return
        if coordinates == "state" and spec.state_size is None:
            raise ValueError("the tube is over the env's physical state, but this driver gives the gate no physical "
                             "state (Gymnasium envs have none: give the host driver a state function, --state-fn); "
                             "or use a tube over 'observation' here")
        sizes = {"observation": spec.obs_size, "observation+action": spec.obs_size + spec.action_size,
                 "state": spec.state_size}
        if coordinates not in sizes:
            raise ValueError(f"the tube is over {coordinates!r}; the tube gate compares {', '.join(sizes)}")
        if self.tube.dim != sizes[coordinates]:
            raise ValueError(f"the tube is over {coordinates!r} of dimension {self.tube.dim}, but this env's "
                             f"{coordinates} has {sizes[coordinates]}; build the tube for this env")

    def with_action(self, spec: LoopSpec) -> bool:
        """Whether the tube lives in observation + action space."""
        if self.tube.coordinates is not None:
            return self.tube.coordinates == "observation+action"
        return self.tube.dim == spec.obs_size + spec.action_size

    def init_step(self):
        return self.aligner.init()

    def compared_slice(self, step_state, step: jax.Array) -> jax.Array:
        """The tube slice the last `score` (at `step`) compared with, int32 (); T past an "outside" horizon."""
        return self.aligner.current(self.tube, step_state, step)

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        if self.needs_state:
            x = ctx.state
        else:
            x = jnp.concatenate([ctx.obs, ctx.novice_action]) if self.with_action(spec) else ctx.obs
        slice_index, step_state = self.aligner.align(self.tube, step_state, ctx.step, x)
        g = ratio(self.tube, slice_index, x)
        return GateScore(enter=g, leave=g), step_state


def check_int_options(gate: "Gate", lowest: dict[str, int]) -> None:
    """ValueError naming the first static option of `gate` that is not an int >= its lowest value."""
    for name, low in lowest.items():
        value = getattr(gate, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
            raise ValueError(f"{gate.name} {name} = {value!r}; allowed: an int >= {low}")


def discrepancy(novice_action: jax.Array, expert_action: jax.Array) -> jax.Array:
    """||π̂(s) − π*(s)||₂², shape (...) for actions (..., action_size)."""
    return jnp.sum((novice_action - expert_action) ** 2, axis=-1)


@struct.dataclass(kw_only=True)
class LazyParams(Params):
    """LazyDAgger's thresholds (Hoque et al. 2021): classifier β+, and their τ_sup, τ_auto."""

    RANGES: ClassVar = {"beta_plus": (0.0, 1.0), "tau_sup": (0.0, INF), "tau_auto": (0.0, INF)}
    beta_plus: jax.Array | float = 0.5
    """Take over when the classifier's P(deviate) exceeds it (0.5: its decision boundary)."""
    tau_sup: jax.Array | float = 0.008
    """'Novice deviates' means ||π̂ − π*||² > τ_sup Σ(high − low)² (their β_H)."""
    tau_auto: jax.Array | float = 0.25
    """Hand back when the measured discrepancy < τ_auto τ_sup Σ(high − low)² (their β_R = τ_auto β_H)."""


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

    Defaults: the reference values τ_sup = 0.008, τ_auto = 0.25 of Hoque et
    al., "LazyDAgger: Reducing Context Switching in Interactive Imitation
    Learning", IEEE CASE 2021.
    """

    name: ClassVar[str] = "lazy"
    Params: ClassVar[type] = LazyParams
    hidden_sizes: tuple[int, ...] = (64, 64)
    train_steps: int = 200
    batch_size: int = 256
    learning_rate: float = 1e-3
    holdout_fraction: float = 0.2

    def __post_init__(self):
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(f"holdout_fraction = {self.holdout_fraction}; allowed: 0 < holdout_fraction < 1")
        for name in ("train_steps", "batch_size"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"{self.name} gate {name} = {value!r}; allowed: an int >= 1")

    def classifier(self, spec: LoopSpec) -> DoubtClassifier:
        return DoubtClassifier(obs_size=spec.obs_size, hidden_sizes=self.hidden_sizes, learning_rate=self.learning_rate)

    def init(self, key: jax.Array, *, spec: LoopSpec, buffer: Buffer, obs_mean: jax.Array,
             obs_std: jax.Array) -> DoubtState:
        return self.classifier(spec).init(key, obs_mean=obs_mean, obs_std=obs_std)

    def deviation_threshold(self, params, spec: LoopSpec) -> jax.Array:
        """β_H = τ_sup Σ(high − low)²."""
        return params.tau_sup * spec.action_range_sq

    def score(self, params, state: DoubtState, step_state, ctx: StepContext, *, spec: LoopSpec):
        prob = self.classifier(spec).prob(state, ctx.obs)
        measured = discrepancy(ctx.novice_action, ctx.expert_action) / self.deviation_threshold(params, spec)
        return GateScore(enter=prob, leave=measured), step_state

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        return params.beta_plus, params.tau_auto

    def update(self, params, state: DoubtState, key: jax.Array, *, buffer: Buffer, novice_fn: NoviceFn,
               spec: LoopSpec, member_actions=None) -> DoubtState:
        label = discrepancy(jax.vmap(novice_fn)(buffer.obs), buffer.action) > self.deviation_threshold(params, spec)
        weight = (buffer.valid() & buffer.holdout).astype(jnp.float32)
        state, _ = self.classifier(spec).train(state, key, buffer.obs, label, weight,
                                               steps=self.train_steps, batch_size=self.batch_size)
        return state


@struct.dataclass(kw_only=True)
class SafeParams(Params):
    """SafeDAgger's one classifier threshold β+ and the deviation label's τ_sup (as LazyDAgger's)."""

    RANGES: ClassVar = {"beta_plus": (0.0, 1.0), "tau_sup": (0.0, INF)}
    beta_plus: jax.Array | float = 0.5
    tau_sup: jax.Array | float = 0.008


@dataclasses.dataclass(frozen=True, kw_only=True)
class SafeGate(LazyGate):
    """SafeDAgger (Zhang & Cho 2017): LazyGate's classifier with one threshold and no hysteresis.

    The expert acts exactly on the steps with P(deviate) > β+ (default 0.5).
    """

    name: ClassVar[str] = "safe"
    Params: ClassVar[type] = SafeParams

    def score(self, params, state: DoubtState, step_state, ctx: StepContext, *, spec: LoopSpec):
        prob = self.classifier(spec).prob(state, ctx.obs)
        return GateScore(enter=prob, leave=prob), step_state

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        # A leave threshold of +inf hands back after every step: the mode has no memory.
        return params.beta_plus, jnp.asarray(INF, jnp.float32)


@struct.dataclass(kw_only=True)
class LazyDistanceParams(HysteresisParams):
    """LazyDAgger's thresholds set from a (β−, β+) pair on the action distance ||π̂ − π*||₂.

    The second reading of the paper's "LazyDAgger … thresholds for the action distance": β_H = β+ (the classifier
    learns "the novice deviates" iff the distance exceeds β+) and β_R = β− (hand back once the measured distance
    falls below β−). Defaults (0.1, 0.5) as the distance oracle's.
    """

    RANGES: ClassVar = {**HysteresisParams.RANGES, "p_take_over": (0.0, 1.0)}
    beta_minus: jax.Array | float = 0.1
    beta_plus: jax.Array | float = 0.5
    p_take_over: jax.Array | float = 0.5
    """Take over when the classifier's P(deviate) exceeds it (0.5: its decision boundary, as `lazy`)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class LazyDistanceGate(LazyGate):
    """LazyDAgger's doubt classifier and hysteresis with (β_H, β_R) = (β+, β−) on the action distance.

    The same classifier, training and hand-back rule as `LazyGate`; only the
    thresholds are in the units of the distance oracle (`distance`), so both
    sweep the paper's distance grid: the expert takes over when the
    classifier's P(||π̂ − π*||₂ > β+) > p_take_over, and hands back once the
    measured ||π̂ − π*||₂ < β− (known while it supervises).
    """

    name: ClassVar[str] = "lazy-distance"
    Params: ClassVar[type] = LazyDistanceParams

    def deviation_threshold(self, params, spec: LoopSpec) -> jax.Array:
        """β_H = β+², in the squared units of `discrepancy`."""
        return params.beta_plus ** 2

    def score(self, params, state: DoubtState, step_state, ctx: StepContext, *, spec: LoopSpec):
        prob = self.classifier(spec).prob(state, ctx.obs)
        return GateScore(enter=prob, leave=jnp.sqrt(discrepancy(ctx.novice_action, ctx.expert_action))), step_state

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        return params.p_take_over, params.beta_minus


ENSEMBLE_DOUBTS = ("both", "spread", "distance")


def member_spread(member_actions: jax.Array) -> jax.Array:
    """sqrt(Σ_i Var_k(π̂_k(s)_i)) of (K, action_size) member actions, shape (): their RMS distance from the mean."""
    return jnp.sqrt(jnp.sum(jnp.var(member_actions, axis=0)))


@struct.dataclass(kw_only=True)
class EnsembleParams(Params):
    """Menda et al.'s two independent thresholds: the novice acts iff distance ≤ τ and variance ≤ χ."""

    RANGES: ClassVar = {"tau": (0.0, INF), "chi": (0.0, INF)}
    tau: jax.Array | float = 0.5
    """τ: largest ||mean novice action − π*(s)||₂ at which the novice may act (action units)."""
    chi: jax.Array | float = 0.25
    """χ: largest summed member variance Σ_i Var_k(π̂_k(s)_i) at which the novice may act (action units²)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnsembleGate(Gate):
    """EnsembleDAgger (Menda et al. 2019): K novices, their mean acts; the expert acts unless both tests pass.

    Menda et al.'s rule, step by step and without memory: the novice acts iff
    ||mean − π*(s)||₂ ≤ τ (the distance test, an oracle: the expert is
    queried at every step) and Σ_i Var_k(π̂_k(s)_i) ≤ χ (the doubt test on
    the ensemble's variance). The score is max(distance / τ, variance / χ),
    compared with 1; `doubt` = "spread" or "distance" keeps one test only.
    Defaults τ = 0.5, χ = 0.25 (= τ²: a spread of 0.5 action units).
    """

    name: ClassVar[str] = "ensemble"
    Params: ClassVar[type] = EnsembleParams
    members: int = 5
    doubt: str = "both"

    def __post_init__(self):
        if self.doubt not in ENSEMBLE_DOUBTS:
            raise ValueError(f"ensemble doubt {self.doubt!r}; allowed: {', '.join(ENSEMBLE_DOUBTS)}")
        if not (isinstance(self.members, int) and not isinstance(self.members, bool) and self.members >= 2):
            raise ValueError(f"ensemble members = {self.members!r}; allowed: an int >= 2")

    @property
    def oracle(self) -> bool:
        return self.doubt != "spread"

    def measures(self, ctx: StepContext) -> tuple[jax.Array, jax.Array]:
        """(||mean − π*(s)||₂, member spread sqrt(Σ_i Var_k)), both (): what both ensemble rules compare."""
        return jnp.sqrt(discrepancy(ctx.novice_action, ctx.expert_action)), member_spread(ctx.member_actions)

    def tests(self, params, ctx: StepContext) -> tuple[jax.Array, jax.Array]:
        """(distance test, variance test) as ratios to their thresholds, both (); the novice passes a test at <= 1."""
        distance, spread = self.measures(ctx)
        return distance / params.tau, spread ** 2 / params.chi

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        distance, variance = self.tests(params, ctx)
        g = {"spread": variance, "distance": distance, "both": jnp.maximum(distance, variance)}[self.doubt]
        return GateScore(enter=g, leave=g), step_state

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        # Leave threshold +inf: no memory, the rule is checked afresh at every step.
        return jnp.asarray(1.0, jnp.float32), jnp.asarray(INF, jnp.float32)


@struct.dataclass(kw_only=True)
class DistanceParams(HysteresisParams):
    """The distance oracle's (β−, β+); default (0.1, 0.5), a row of the paper's LazyDAgger table."""

    beta_minus: jax.Array | float = 0.1
    beta_plus: jax.Array | float = 0.5


@struct.dataclass(kw_only=True)
class EnsembleHysteresisParams(DistanceParams):
    """(β−, β+) of the coupled ensemble rule: the distance oracle's defaults (0.1, 0.5)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnsembleHysteresisGate(EnsembleGate):
    """A variant of EnsembleDAgger with LazyDAgger's hysteresis: one score, two thresholds.

    Score = max(spread, distance) (or one of them, `doubt`), with spread =
    sqrt(Σ_i Var_k(π̂_k(s)_i)), compared with β+ to take over and β− to hand
    back: Menda's two tests coupled as τ = β and χ = β². Not Menda et al.'s
    rule (that is `EnsembleGate`); kept to compare with LazyDAgger-style gates.
    """

    name: ClassVar[str] = "ensemble-hysteresis"
    Params: ClassVar[type] = EnsembleHysteresisParams

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        distance, spread = self.measures(ctx)
        g = {"spread": spread, "distance": distance, "both": jnp.maximum(spread, distance)}[self.doubt]
        return GateScore(enter=g, leave=g), step_state

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        return params.beta_plus, params.beta_minus


@dataclasses.dataclass(frozen=True, kw_only=True)
class DistanceGate(Gate):
    """The oracle: doubt = the true ||π̂(s) − π*(s)||₂ (the paper's "distance expert" sweep)."""

    name: ClassVar[str] = "distance"
    Params: ClassVar[type] = DistanceParams

    @property
    def oracle(self) -> bool:
        return True

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        g = jnp.sqrt(discrepancy(ctx.novice_action, ctx.expert_action))
        return GateScore(enter=g, leave=g), step_state


def linear_schedule(params, iteration: jax.Array) -> jax.Array:
    """β_i = max(0, β_0 − step · i), shape ()."""
    return jnp.maximum(params.beta0 - params.step * jnp.asarray(iteration, jnp.float32), 0.0)


def exponential_schedule(params, iteration: jax.Array) -> jax.Array:
    """β_i = β_0 decay^i (Ross et al.'s β_i = p^(i−1)), shape ()."""
    return params.beta0 * params.decay ** jnp.asarray(iteration, jnp.float32)


DAGGER_SCHEDULES: dict[str, Callable] = {"linear": linear_schedule, "exponential": exponential_schedule}
"""DAgger's named schedules (what a sweep file can spell): `schedule(params, iteration) -> β_i`."""


@struct.dataclass(kw_only=True)
class DAggerParams(Params):
    """DAgger's mixing schedule: β_0 and the per-iteration decrease (linear) or factor (exponential)."""

    RANGES: ClassVar = {"beta0": (0.0, 1.0), "step": (0.0, 1.0), "decay": (0.0, 1.0)}
    beta0: jax.Array | float = 1.0
    """Expert probability β_0 at iteration 0."""
    step: jax.Array | float = 0.1
    """Linear schedule: β_i = max(0, β_0 − step · i) (the novice's share grows by `step` per iteration)."""
    decay: jax.Array | float = 0.5
    """Exponential schedule: β_i = β_0 decay^i (Ross et al.'s β_i = p^(i−1))."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class DAggerGate(Gate):
    """DAgger (Ross et al. 2011): the expert acts with probability β_i at every step of iteration i.

    `schedule` "linear" (the default: the paper, §2.1, describes DAgger's
    novice probability as increasing linearly) gives β_i = max(0, β_0 −
    step · i); "exponential" gives β_i = β_0 decay^i, Ross et al.'s
    β_i = p^(i−1). Any callable `schedule(params, iteration) -> β_i` (traced,
    shape ()) works too, as imitation's `BetaSchedule` (the API's; a sweep
    file names one of `DAGGER_SCHEDULES`). Classic DAgger labels every visited state: its registry
    entry sets `label_all`. As in every algorithm of this loop, an expert
    action that is executed carries the loop's noise σ (`LoopParams.sigma`;
    Ross et al. execute the expert's action unperturbed: set σ = 0 for that).
    """

    name: ClassVar[str] = "dagger"
    Params: ClassVar[type] = DAggerParams
    schedule: str | Callable = "linear"

    def __post_init__(self):
        if not callable(self.schedule) and self.schedule not in DAGGER_SCHEDULES:
            raise ValueError(f"dagger schedule {self.schedule!r}; allowed: {', '.join(DAGGER_SCHEDULES)} or a "
                             "callable schedule(params, iteration) -> beta")

    def beta(self, params, iteration: jax.Array) -> jax.Array:
        """β_i, shape ()."""
        schedule = self.schedule if callable(self.schedule) else DAGGER_SCHEDULES[self.schedule]
        return jnp.asarray(schedule(params, iteration), jnp.float32)

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        g = (jax.random.uniform(ctx.key) < self.beta(params, ctx.iteration)).astype(jnp.float32)
        return GateScore(enter=g, leave=g), step_state

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        return jnp.asarray(0.5, jnp.float32), jnp.asarray(INF, jnp.float32)


@dataclasses.dataclass(frozen=True, kw_only=True)
class BCGate(Gate):
    """Behavioural cloning: the expert never acts; the novice learns from the expert demonstrations only.

    Collection episodes still run (the novice alone) to report collect/*
    metrics; they add no labels. Needs a non-empty demonstration set.
    """

    name: ClassVar[str] = "bc"
    interactive: ClassVar[bool] = False

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        never = jnp.asarray(-INF, jnp.float32)
        return GateScore(enter=never, leave=never), step_state

    def thresholds(self, params) -> tuple[jax.Array, jax.Array]:
        return jnp.asarray(INF, jnp.float32), jnp.asarray(INF, jnp.float32)
