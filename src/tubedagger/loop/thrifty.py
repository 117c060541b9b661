"""ThriftyDAgger (Hoque et al., CoRL 2021): take over on novelty or risk, thresholds set for a target rate.

Two estimates of the current novice π̂ (the mean of K members) at a state s:

* novelty ν(s) = (1/a) Σ_i Var_k(π̂_k(s)_i), the ensemble's variance (their Sec. IV-A);
* safety Q(s, a) = min(Q_1, Q_2)(s, a), a twin critic of π̂ trained by TD on the rollouts (Sec. IV-B),
  read as risk = the lack of safety at a = π̂(s).

Switching (their Eq. 2-3, with the context switch of LazyDAgger's hysteresis):

* to the expert when ν(s) > δ_h or Q(s, π̂(s)) < β_h;
* back to the novice when ‖π̂(s) − π*(s)‖² < δ_r and Q(s, π̂(s)) > β_r.

The thresholds come from data, for a target intervention rate α_h (the
gate's parameter, swept like β): after each retraining of the novice
(`update`) δ_h is the (1 − α_h) quantile of ν over the previous
iteration's autonomous collection states (before the first collection: the
dataset's states, as the original uses held-out demonstrations), β_h the
α_h quantile of Q(s, π̂(s)) over the same states, β_r its median, and δ_r
the mean of ‖π̂(s) − a*‖² over the dataset. So about α_h of the states the
novice visits alone exceed each take-over threshold.

Choices the original leaves open or makes differently here (our reading):

* `risk = "failure"` (the default): the critic estimates 1 − the discounted
  probability of failing, Q = 1 − E[γ^k] for a failure k steps ahead (1 for
  a novice that never fails): a failing end (the env protocol's failure: a
  fall, a crash) backs up 0, an end without failure (a truncation, a goal)
  1, other steps (1 − γ) + γ Q(s', π̂(s')). (A success-style backup γ Q'
  with 1 at the horizon would measure the time left to the horizon on a
  survival task, not its risk.) `risk = "success"` is Hoque et al.'s
  critic of the discounted probability of success: a goal reached (an
  episode end that is not a failure, before the horizon) backs up 1, every
  other end 0. Use "success" where an env has a goal (nav2d), "failure"
  where success is surviving (the pendulums, ant, halfcheetah: their episodes
  end only by failing or at the horizon, and a success-based critic would see
  no success).
* The critic learns from every episode of the iteration (collection and
  evaluation, as the original adds its test rollouts), from the start of the
  run, in a ring of `risk_capacity` transitions; the risk test is off until
  it has seen one iteration.
* The thresholds are refitted once per iteration (after the novice's
  retraining), not after every episode.
* δ_r is fitted on the training rows of the dataset (the original: its
  replay buffer).

Meeting the target rate (`rate_control`). The rate α_h asks for is the
share of the novice's decisions (defined below) at which the take-over test
fires. Refitting quantiles does not deliver it: a novice's novelty grows
along its own run, so the (1 − α_h) quantile of one run's states fires near
that run's 90% point, the next run is shorter, and a take-over that lasts
leaves one decision sequence per episode (measured for α_h 0.1: 1.6% on
inverted_pendulum, 2.5% on inverted_double_pendulum, 14.7% on ant;
BENCHMARKS-HISTORY.md "ThriftyDAgger's target rate"). Two rules:

* `"track"` (the default; our addition, not in Hoque et al.): adaptive
  conformal inference (Gibbs & Candès, NeurIPS 2021) on the combined score
  c(s) = max(ν/δ_h, 1 + β_h − Q) of the refitted thresholds. At a decision
  the test fires when c(s) exceeds the (1 − α_t) quantile of c over the
  reference states, and α_t ← α_t + η (α_h − 1[fired]), carried from step to
  step and, through `observe`, from episode to episode and iteration to
  iteration (the mean over an iteration's parallel collection episodes).
  Then for any sequence of finite scores, over the T decisions of a run,
  |fired share − α_h| ≤ B (1 + η) / (η T) (B the collection episodes per
  iteration; α_t stays in [−η, 1 + η], as nothing fires at α_t ≤ 0 and
  everything at α_t ≥ 1): the target is met as the run grows, whatever the
  novice does. A NaN score always fires (every gate fails towards the
  expert) and falls outside the bound.
  At α_t = α_h the test is the quantile rule on the union of both tests.
* `"refit"`: Hoque et al.'s rule as above, the thresholds fixed between
  refits (the original refits after every episode; with one collection
  episode per iteration, as here, that is once per iteration).

The achieved share is a diagnostic either way (`intervention_rate`: context
switches / decisions so far in the run, from the recorded episodes). A
decision is a step the novice starts in control of a collection episode
where it acts or a context switch happens; a take-over at once after a
hand-back only continues the expert's control (the switch count does not
count it) and is no decision, for the tracking as for the rate.

Diagnostics: `novelty_threshold` (δ_h), `safety_threshold` (β_h),
`safety_back` (β_r), `discrepancy_threshold` (δ_r), `critic_loss`,
`intervention_rate`, `rate_level` (α_t at the iteration's end; "track").
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax
from flax import struct

from tubedagger.loop.gates import Gate, GateScore, LoopSpec, StepContext, check_int_options, discrepancy
from tubedagger.loop.novice import MLP
from tubedagger.loop.params import Params

THRIFTY_RISKS = ("failure", "success")
THRIFTY_RATE_CONTROLS = ("track", "refit")


def novelty(member_actions: jax.Array) -> jax.Array:
    """ν (): the mean over action dimensions of the members' variance, of member_actions (K, a)."""
    return jnp.mean(jnp.var(member_actions, axis=0))


def take_over_score(nu, safety, thresholds) -> jax.Array:
    """> 1 exactly when ν > δ_h or Q < β_h (each test off while its threshold is not finite)."""
    return jnp.maximum(nu / thresholds.novelty, 1.0 + (thresholds.safety - safety))


def hand_back_score(distance_sq, safety, thresholds) -> jax.Array:
    """< 1 exactly when ‖π̂ − π*‖² < δ_r and Q > β_r."""
    return jnp.maximum(distance_sq / thresholds.discrepancy, 1.0 + (thresholds.safety_back - safety))


@struct.dataclass(kw_only=True)
class ThriftyParams(Params):
    """α_h, the target intervention rate: the share of the novice's decisions at which the take-over test
    fires (see the module docstring: met by `rate_control = "track"`)."""

    RANGES: ClassVar = {"alpha_h": (0.0, 1.0)}
    alpha_h: jax.Array | float = 0.1


@struct.dataclass(kw_only=True)
class Thresholds:
    novelty: jax.Array
    """δ_h (): take over when ν > δ_h (+inf: off)."""
    safety: jax.Array
    """β_h (): take over when Q < β_h (-inf: off)."""
    safety_back: jax.Array
    """β_r (): hand back only when Q > β_r."""
    discrepancy: jax.Array
    """δ_r (): hand back only when ‖π̂ − π*‖² < δ_r."""


@struct.dataclass(kw_only=True)
class Transitions:
    """A ring of the critic's transitions (capacity C)."""

    obs: jax.Array
    """(C, obs_size) s."""
    action: jax.Array
    """(C, action_size) the executed a."""
    next_obs: jax.Array
    """(C, obs_size) s'."""
    target: jax.Array
    """(C,) the backup's terminal value at an end (0 or 1), NaN where the episode goes on (bootstrap)."""
    count: jax.Array
    """() int32 transitions added so far (the ring holds the last C)."""


@struct.dataclass(kw_only=True)
class ThriftyState:
    thresholds: Thresholds
    critic: Any
    """(params of Q_1, Q_2 stacked on a leading (2,) axis)."""
    target_critic: Any
    opt_state: Any
    transitions: Transitions
    autonomous: jax.Array
    """(S, obs_size) the last collection's autonomous states, NaN rows unused."""
    critic_loss: jax.Array
    obs_mean: jax.Array
    """(obs_size,) the loop's input scaling: the critic sees the novice's inputs."""
    obs_std: jax.Array
    reference: jax.Array
    """(S,) the combined scores c of the reference states, ascending, +inf past `reference_count`."""
    reference_count: jax.Array
    """() int32 valid entries of `reference`."""
    level_offset: jax.Array
    """() α_t − α_h carried between episodes ("track")."""
    decisions: jax.Array
    """() float32 the novice's decisions so far in the run (collection episodes)."""
    fired: jax.Array
    """() float32 the decisions at which the expert took over."""


@struct.dataclass
class TrackingStep:
    """Per-episode state of the rate tracking: α_t − α_h − `level_offset`, moved at each decision."""

    delta: jax.Array


@dataclasses.dataclass(frozen=True, kw_only=True)
class ThriftyGate(Gate):
    """ThriftyDAgger's gate (see the module docstring)."""

    name: ClassVar[str] = "thrifty"
    Params: ClassVar[type] = ThriftyParams
    members: int = 5
    risk: str = "failure"
    gamma: float = 0.99
    """The critic's discount."""
    critic_hidden: tuple[int, ...] = (64, 64)
    critic_steps: int = 200
    critic_batch: int = 256
    learning_rate: float = 1e-3
    target_rate: float = 0.995
    """Polyak factor of the target critic, per step."""
    risk_capacity: int = 65536
    autonomous_capacity: int = 4096
    rate_control: str = "track"
    """How the target rate α_h is met: "track" (adaptive conformal inference) or "refit" (Hoque et al.)."""
    rate_step: float = 0.05
    """η of the tracking: the step of α_t per decision."""

    def __post_init__(self):
        if self.risk not in THRIFTY_RISKS:
            raise ValueError(f"thrifty risk {self.risk!r}; allowed: {', '.join(THRIFTY_RISKS)}")
        if self.rate_control not in THRIFTY_RATE_CONTROLS:
            raise ValueError(f"thrifty rate_control {self.rate_control!r}; allowed: "
                             f"{', '.join(THRIFTY_RATE_CONTROLS)}")
        if not (isinstance(self.rate_step, float) and 0.0 < self.rate_step <= 1.0):
            raise ValueError(f"thrifty rate_step = {self.rate_step!r}; allowed: a float in (0, 1]")
        check_int_options(self, {"members": 2, "critic_steps": 1, "critic_batch": 1, "risk_capacity": 16,
                                 "autonomous_capacity": 16})
        for name in ("gamma", "target_rate"):
            value = getattr(self, name)
            if not (isinstance(value, float) and 0.0 < value < 1.0):
                raise ValueError(f"thrifty {name} = {value!r}; allowed: a float in (0, 1)")

    # -- the critic ------------------------------------------------------------------------------------------

    @property
    def _network(self) -> MLP:
        return MLP(hidden_sizes=tuple(self.critic_hidden), out_size=1)

    def _q(self, critic, obs, action, state) -> jax.Array:
        """(2,) Q_1, Q_2 at (s, a); inputs scaled by the loop's scaling."""
        x = jnp.concatenate([(obs - state.obs_mean) / state.obs_std, action])
        return jax.vmap(lambda p: self._network.apply(p, x)[0])(critic)

    def safety(self, state, obs, action) -> jax.Array:
        """Q(s, a) = min(Q_1, Q_2) ()."""
        return jnp.min(self._q(state.critic, obs, action, state))

    # -- the gate protocol -----------------------------------------------------------------------------------

    def init(self, key, *, spec: LoopSpec, buffer, obs_mean, obs_std):
        m, a = spec.obs_size, spec.action_size
        dummy = jnp.zeros((m + a,), jnp.float32)
        critic = jax.vmap(lambda k: self._network.init(k, dummy))(jax.random.split(key, 2))
        off = Thresholds(novelty=jnp.asarray(jnp.inf), safety=jnp.asarray(-jnp.inf),
                         safety_back=jnp.asarray(-jnp.inf), discrepancy=jnp.asarray(jnp.inf))
        c = self.risk_capacity
        return ThriftyState(
            thresholds=off, critic=critic, target_critic=critic, opt_state=optax.adam(self.learning_rate).init(critic),
            transitions=Transitions(obs=jnp.zeros((c, m)), action=jnp.zeros((c, a)), next_obs=jnp.zeros((c, m)),
                                    target=jnp.full((c,), jnp.nan), count=jnp.zeros((), jnp.int32)),
            autonomous=jnp.full((self.autonomous_capacity, m), jnp.nan), critic_loss=jnp.asarray(jnp.nan),
            obs_mean=jnp.asarray(obs_mean, jnp.float32), obs_std=jnp.asarray(obs_std, jnp.float32),
            reference=jnp.full((self.autonomous_capacity,), jnp.inf), reference_count=jnp.zeros((), jnp.int32),
            level_offset=jnp.zeros(()), decisions=jnp.zeros(()), fired=jnp.zeros(()))

    def init_step(self):
        return TrackingStep(delta=jnp.zeros(()))

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        nu = novelty(ctx.member_actions)
        safety = self.safety(state, ctx.obs, ctx.novice_action)
        enter = take_over_score(nu, safety, state.thresholds)
        leave = hand_back_score(discrepancy(ctx.novice_action, ctx.expert_action), safety, state.thresholds)
        if self.rate_control == "track":
            level = params.alpha_h + state.level_offset + step_state.delta
            # > 1 exactly when c exceeds the (1 − α_t) quantile (NaN: take over, as every gate fails).
            enter = enter - level_cut(state.reference, state.reference_count, level) + 1.0
            fired = ~(enter <= 1.0)
            decides = _counted_decision(ctx, fired)
            move = self.rate_step * (params.alpha_h - fired.astype(jnp.float32))
            step_state = TrackingStep(delta=step_state.delta + jnp.where(decides, move, 0.0))
        return GateScore(enter=enter, leave=leave), step_state

    def thresholds(self, params):
        return jnp.float32(1.0), jnp.float32(1.0)

    def update(self, params, state, key, *, buffer, novice_fn, spec, member_actions):
        """Refit the thresholds for the retrained novice (see the module docstring)."""
        rows = buffer.valid() & ~buffer.holdout
        distance = jax.vmap(lambda o, a: discrepancy(novice_fn(o), a))(buffer.obs, buffer.action)
        delta_r = jnp.sum(jnp.where(rows, distance, 0.0)) / jnp.maximum(jnp.sum(rows), 1)
        seen = ~jnp.isnan(state.autonomous[:, 0])
        # Before the first collection: the dataset's states (the original's held-out demonstrations).
        use_dataset = ~jnp.any(seen)
        obs = jnp.where(use_dataset, _first_rows(buffer.obs, state.autonomous.shape[0]), jnp.nan_to_num(state.autonomous))
        weight = jnp.where(use_dataset, _first_rows(buffer.valid(), state.autonomous.shape[0]), seen)
        nu = jax.vmap(lambda o: novelty(member_actions(o)))(obs)
        safety = jax.vmap(lambda o: self.safety(state, o, novice_fn(o)))(obs)
        alpha = params.alpha_h
        critic_ready = state.transitions.count > 0
        thresholds = Thresholds(
            # Floored: ν / 0 would be NaN (maximal doubt) where the members agree exactly.
            novelty=jnp.where(jnp.any(weight), jnp.maximum(_quantile(nu, weight, 1.0 - alpha), 1e-12), jnp.inf),
            safety=jnp.where(critic_ready, _quantile(safety, weight, alpha), -jnp.inf),
            safety_back=jnp.where(critic_ready, _quantile(safety, weight, 0.5), -jnp.inf),
            discrepancy=jnp.where(jnp.any(rows), jnp.maximum(delta_r, 1e-12), jnp.inf))
        combined = jax.vmap(lambda n, q: take_over_score(n, q, thresholds))(nu, safety)
        valid = weight & ~jnp.isnan(combined)
        return state.replace(thresholds=thresholds, reference=jnp.sort(jnp.where(valid, combined, jnp.inf)),
                             reference_count=jnp.sum(valid).astype(jnp.int32))

    def observe(self, params, state, key, *, episodes, collect, buffer, spec, member_actions):
        novice_fn = lambda o: jnp.clip(jnp.mean(member_actions(o), axis=0), spec.action_low, spec.action_high)  # noqa: E731
        decisions, fired = _decisions(episodes, collect)  # (B,) each
        # The tracking's α_t at each episode's end, recounted from what the episodes recorded; the level
        # goes on from their mean (which keeps α_t in [−η, 1 + η] and the rate bound of the docstring).
        moved = self.rate_step * (params.alpha_h * decisions - fired)
        offset = state.level_offset + jnp.sum(moved) / jnp.maximum(jnp.sum(collect), 1)
        state = state.replace(transitions=self._add(state.transitions, episodes),
                              autonomous=_autonomous(episodes, collect, state.autonomous.shape[0]),
                              level_offset=offset if self.rate_control == "track" else state.level_offset,
                              decisions=state.decisions + jnp.sum(decisions), fired=state.fired + jnp.sum(fired))
        return self._train_critic(state, key, novice_fn)

    def diagnostics(self, params, state):
        t = state.thresholds
        rate = jnp.where(state.decisions > 0, state.fired / jnp.maximum(state.decisions, 1.0), jnp.nan)
        return {"novelty_threshold": t.novelty, "safety_threshold": t.safety, "safety_back": t.safety_back,
                "discrepancy_threshold": t.discrepancy, "critic_loss": state.critic_loss,
                "intervention_rate": rate, "rate_level": params.alpha_h + state.level_offset}

    # -- pieces ----------------------------------------------------------------------------------------------

    def _add(self, ring: Transitions, episodes) -> Transitions:
        """The live steps of all episodes (B, T) as transitions (s_t, a_t, s_{t+1}, terminal value)."""
        alive = episodes.alive > 0
        ends = alive & ~jnp.concatenate([alive[:, 1:], jnp.zeros_like(alive[:, :1])], axis=1)
        failed = episodes.failed > 0
        horizon_end = ends & (jnp.arange(alive.shape[1]) == alive.shape[1] - 1) & ~failed
        if self.risk == "failure":
            terminal = jnp.where(failed, 0.0, 1.0)  # a failing end 0; any other end (truncation, goal) 1
        else:
            terminal = jnp.where(failed | horizon_end, 0.0, 1.0)  # only a goal reached before the horizon is 1
        target = jnp.where(ends, terminal, jnp.nan)
        next_obs = jnp.concatenate([episodes.obs[:, 1:], episodes.obs[:, -1:]], axis=1)
        rows = alive.reshape(-1) & jnp.all(jnp.isfinite(episodes.obs), axis=-1).reshape(-1)
        position = ring.count + jnp.cumsum(rows) - 1
        index = jnp.where(rows, position % ring.obs.shape[0], ring.obs.shape[0])
        m, a = ring.obs.shape[1], ring.action.shape[1]

        def put(old, new):
            return old.at[index].set(new.astype(old.dtype), mode="drop")

        return Transitions(obs=put(ring.obs, episodes.obs.reshape(-1, m)),
                           action=put(ring.action, episodes.action.reshape(-1, a)),
                           next_obs=put(ring.next_obs, next_obs.reshape(-1, m)),
                           target=put(ring.target, target.reshape(-1)),
                           count=ring.count + jnp.sum(rows).astype(jnp.int32))

    def _train_critic(self, state, key, novice_fn):
        ring = state.transitions
        size = jnp.minimum(ring.count, ring.obs.shape[0])
        optimizer = optax.adam(self.learning_rate)

        def loss_fn(critic, target_critic, idx):
            s, a, s2, end = ring.obs[idx], ring.action[idx], ring.next_obs[idx], ring.target[idx]
            q = jax.vmap(lambda o, u: self._q(critic, o, u, state))(s, a)  # (batch, 2)
            q_next = jax.vmap(lambda o: jnp.min(self._q(target_critic, o, novice_fn(o), state)))(s2)
            # Failure risk: Q is 1 − the discounted probability of failing, so a step that goes on backs up
            # (1 − γ) + γ Q' (a novice that never fails has Q = 1); success: Hoque et al.'s γ Q'.
            carry_on = (1.0 - self.gamma) + self.gamma * q_next if self.risk == "failure" else self.gamma * q_next
            backup = jax.lax.stop_gradient(jnp.where(jnp.isnan(end), carry_on, end))
            return jnp.mean((q - backup[:, None]) ** 2)

        def body(carry, step_key):
            critic, target_critic, opt_state = carry
            idx = jax.random.randint(step_key, (self.critic_batch,), 0, jnp.maximum(size, 1))
            loss, grads = jax.value_and_grad(loss_fn)(critic, target_critic, idx)
            updates, opt_state = optimizer.update(grads, opt_state, critic)
            critic = optax.apply_updates(critic, updates)
            target_critic = optax.incremental_update(critic, target_critic, 1.0 - self.target_rate)
            return (critic, target_critic, opt_state), loss

        (critic, target_critic, opt_state), losses = jax.lax.scan(
            body, (state.critic, state.target_critic, state.opt_state), jax.random.split(key, self.critic_steps))
        trained = state.replace(critic=critic, target_critic=target_critic, opt_state=opt_state,
                                critic_loss=losses[-1])
        return jax.tree_util.tree_map(lambda new, old: jnp.where(size > 0, new, old), trained, state)


def _first_rows(array: jax.Array, n: int) -> jax.Array:
    """The first n rows of array (N, ...), padded with zeros (or False) when N < n."""
    if array.shape[0] >= n:
        return array[:n]
    return jnp.concatenate([array, jnp.zeros((n - array.shape[0],) + array.shape[1:], array.dtype)])


def _autonomous(episodes, collect: jax.Array, capacity: int) -> jax.Array:
    """(capacity, obs_size): the live autonomous collection states of this iteration, in order; NaN rows unused."""
    m = episodes.obs.shape[-1]
    rows = ((episodes.alive > 0) & ~episodes.expert_acts & collect[:, None]).reshape(-1)
    rows &= jnp.all(jnp.isfinite(episodes.obs), axis=-1).reshape(-1)
    index = jnp.where(rows, jnp.cumsum(rows) - 1, capacity)  # past the capacity: dropped
    return jnp.full((capacity, m), jnp.nan).at[index].set(episodes.obs.reshape(-1, m), mode="drop")


def level_cut(reference: jax.Array, count: jax.Array, level: jax.Array) -> jax.Array:
    """The (1 − level) quantile of the first `count` entries of `reference` (S,) (ascending): +inf for
    level ≤ 0 (never fire), −inf for level ≥ 1 (always), 1 (the refit rule's cut) when count is 0."""
    n = jnp.maximum(count, 1)
    index = jnp.clip(jnp.floor((1.0 - level) * n).astype(jnp.int32), 0, n - 1)
    cut = jnp.where(level <= 0.0, jnp.inf, jnp.where(level >= 1.0, -jnp.inf, reference[index]))
    return jnp.where(count > 0, cut, 1.0)


def _counted_decision(ctx: StepContext, fired: jax.Array) -> jax.Array:
    """() bool: this step is a decision the rate counts: the novice starts it in control of a collection
    episode and either acts or takes a context switch. A take-over at once after a hand-back only continues
    the expert's control (no switch is counted), so it counts neither way: then the recorded episodes
    (`_decisions`) recount exactly what the tracking saw."""
    autonomous = jnp.asarray(True) if ctx.autonomous is None else ctx.autonomous
    before = jnp.asarray(False) if ctx.expert_acted_before is None else ctx.expert_acted_before
    return autonomous & (~fired | ~before)


def _decisions(episodes, collect: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(B,) float32 each: the novice's decisions in each collection episode (live steps it started in
    control of: where the expert did not act, or took over) and those that fired (the switches)."""
    live = (episodes.alive > 0) & collect[:, None]
    fired = live & episodes.switched
    decided = live & (~episodes.expert_acts | episodes.switched)
    return jnp.sum(decided, axis=1).astype(jnp.float32), jnp.sum(fired, axis=1).astype(jnp.float32)


def _quantile(values: jax.Array, weight: jax.Array, q) -> jax.Array:
    """The q-quantile of values (N,) over the rows where weight (N,) is true (NaN when none)."""
    return jnp.nanquantile(jnp.where(weight, values, jnp.nan), q)
