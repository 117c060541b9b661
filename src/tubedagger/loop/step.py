"""One step of Algorithm 1, shared by the compiled loop and host-side drivers.

Per step t of an episode, given what the gate may look at (`StepContext`):

    episode, decision = decide(gate, params, gate_state, episode, ctx, spec=spec, gated=True)
    action, not_finite = executed_action(decision, proposed=ctx.novice_action, expert_action=ctx.expert_action,
                                         unit_noise=z, sigma=params.loop.sigma, low=-1.0, high=1.0)

`decide` scores the state with the gate and runs the mode logic
(`hysteresis.mode_step`); `executed_action` picks the novice's proposal or
the expert's action with Gaussian noise, ã = clip(a* + σ z); `gated_step`
is the two from the step's inputs, the per-step function of every gated
episode (`loop.core.IterationCore.policy_step` for the novice being
trained, `experiments.play.play_gated` for a saved policy). All are pure
and jittable: the compiled loop (`loop.run`) calls them inside its episode
(`envs.rollout.unroll`), and a driver for an env that is not traced calls a
jitted `policy_step` once per env step. None knows the env.

`StepRecord` names what the compiled loop keeps of each step.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from tubedagger.envs.rollout import noisy_expert_action
from tubedagger.loop.gates import Gate, LoopSpec, StepContext
from tubedagger.loop.hysteresis import ModeState, mode_init, mode_step
from tubedagger.loop.params import RunParams


@struct.dataclass(kw_only=True)
class EpisodeState:
    """What the step logic carries from one step of an episode to the next."""

    mode: ModeState
    """Autonomous or supervised, and who acted last."""
    gate: Any
    """The gate's per-step state (`gate.init_step()`: e.g. an aligner's)."""


def episode_start(gate: Gate) -> EpisodeState:
    """The state at an episode start: autonomous, the gate's fresh per-step state."""
    return EpisodeState(mode=mode_init(), gate=gate.init_step())


@struct.dataclass(kw_only=True)
class Decision:
    """Who acts at one step (all () arrays)."""

    expert_acts: jax.Array
    """bool: the expert acts (its noisy action is executed, its action labelled)."""
    switched: jax.Array
    """bool: a novice → expert hand-over happens at this step."""
    score: jax.Array
    """float32: the gate's enter score (its doubt)."""
    nonfinite_score: jax.Array
    """bool: the score was NaN or ±inf-undefined (NaN): treated as maximal doubt, the expert takes over."""


def decide(gate: Gate, params: RunParams, gate_state, episode: EpisodeState, ctx: StepContext, *,
           spec: LoopSpec, gated: jax.Array | bool = True) -> tuple[EpisodeState, Decision]:
    """Score the state and run the mode logic; returns (next episode state, decision).

    `gated` False (evaluation episodes) keeps the novice in control and the
    mode unchanged; a gate that is not interactive (BC) is never gated.
    """
    gated = jnp.asarray(gated) & gate.interactive
    ctx = ctx.replace(autonomous=~episode.mode.supervised & gated, expert_acted_before=episode.mode.expert_acted)
    score, gate_step = gate.score(params.gate, gate_state, episode.gate, ctx, spec=spec)
    enter_threshold, leave_threshold = gate.thresholds(params.gate)
    next_mode, out = mode_step(episode.mode, score.enter, score.leave,
                               enter_threshold=enter_threshold, leave_threshold=leave_threshold)
    next_mode = jax.tree_util.tree_map(lambda a, b: jnp.where(gated, a, b), next_mode, episode.mode)
    decision = Decision(expert_acts=out.expert_acts & gated, switched=out.switched & gated,
                        score=jnp.asarray(score.enter, jnp.float32), nonfinite_score=jnp.isnan(score.enter))
    return EpisodeState(mode=next_mode, gate=gate_step), decision


def episode_randomness(episode_key: jax.Array, horizon: int, action_size: int
                       ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(reset key (2,), gate keys (horizon, 2), unit noise z (horizon, action_size)) of one episode's key.

    Both drivers draw an episode's randomness here, up front and batched
    (threefry inside the per-step scan would cost more than a nav2d step):
    the env's reset gets the reset key (the host driver: `reset_seed` of it),
    the gate the step's key, the noisy expert the step's z.
    """
    reset_key, gate_key, noise_key = jax.random.split(episode_key, 3)
    return reset_key, jax.random.split(gate_key, horizon), jax.random.normal(noise_key, (horizon, action_size))


def reset_seed(reset_key: jax.Array) -> jax.Array:
    """() int32 in [0, 2^31 - 1): the seed a host-stepped env's `reset(seed=...)` gets for a reset key."""
    return jax.random.randint(reset_key, (), 0, 2 ** 31 - 1)


def executed_action(decision: Decision, *, proposed: jax.Array, expert_action: jax.Array, unit_noise: jax.Array,
                    sigma: jax.Array, low: float, high: float) -> tuple[jax.Array, jax.Array]:
    """(the action sent to the env (action_size,), bool () whether the chosen action was not finite).

    clip(a* + σ z) when the expert acts, else the proposal. A chosen action
    with a NaN or inf entry is never executed: a non-finite expert action
    falls back to the novice's proposal if that is finite, and otherwise
    (a non-finite observation) the zero action, the middle of the box.
    """
    noisy = noisy_expert_action(expert_action, sigma * unit_noise, low=low, high=high)
    chosen = jnp.where(decision.expert_acts, noisy, proposed)
    bad = ~jnp.all(jnp.isfinite(chosen))
    fallback = jnp.where(jnp.all(jnp.isfinite(proposed)), proposed, jnp.zeros_like(proposed))
    return jnp.where(bad, fallback, chosen), bad


def gated_step(gate: Gate, params: RunParams, gate_state, episode: EpisodeState, *, spec: LoopSpec, obs, proposed,
               members, expert_action, t, iteration, key, unit_noise, gated=True, state=None,
               expert_take_over=None) -> tuple[EpisodeState, Decision, jax.Array, jax.Array]:
    """One gated step: what the gate sees (`StepContext`), its decision, the executed action.

    obs (obs_size,), proposed (action_size,) the novice's action, members (members, action_size) its
    ensemble's, expert_action (action_size,) π*(s), unit_noise z (action_size,); `state` (n,) the env's
    physical state (passed on only to a gate that reads it); `expert_take_over` the expert's own flag, ()
    float32 or None. Returns (next episode state, decision, the action to execute (action_size,), bool ()
    whether the chosen action was not finite and a fallback is executed).
    """
    ctx = StepContext(step=t, iteration=iteration, obs=obs, novice_action=proposed, member_actions=members,
                      expert_action=expert_action, key=key, state=state if gate.needs_state else None,
                      expert_take_over=expert_take_over)
    episode, decision = decide(gate, params, gate_state, episode, ctx, spec=spec, gated=gated)
    action, bad = executed_action(decision, proposed=proposed, expert_action=expert_action, unit_noise=unit_noise,
                                  sigma=params.loop.sigma, low=spec.action_low, high=spec.action_high)
    return episode, decision, action, bad


@struct.dataclass(kw_only=True)
class StepRecord:
    """What the compiled loop keeps of one step (one env); alive-masked where it matters."""

    obs: jax.Array
    """(obs_size,) s_t."""
    action: jax.Array
    """(action_size,) the executed action (the novice's proposal or the noisy expert's action)."""
    expert_action: jax.Array
    """(action_size,) π*(s_t), the label."""
    reward: jax.Array
    """() reward of the step, 0 once the episode is over."""
    alive: jax.Array
    """() 1.0 while the episode runs (before its first done)."""
    expert_acts: jax.Array
    """() bool, the expert acted at a live step."""
    switched: jax.Array
    """() bool, a hand-over at a live step."""
    failed: jax.Array
    """() 1.0 at the live step whose done is a failure."""
    score: jax.Array
    """() the gate's enter score."""
    nonfinite_obs: jax.Array
    """() bool, a live step whose observation had a NaN or inf entry."""
    nonfinite_score: jax.Array
    """() bool, a live step whose doubt score was NaN (the expert took over)."""
    nonfinite_action: jax.Array
    """() bool, a live step whose chosen action was not finite (a fallback was executed instead)."""
