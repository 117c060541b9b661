"""HG-DAgger (Kelly et al., ICRA 2019): the expert decides when to take over and when to hand back.

The novice acts until the expert intervenes; the expert acts until it hands
control back; only the expert's steps are labelled (the iteration core's
labels of a gate without label-all). Who decides, step by step:

* a host expert that answers `host.callable_expert.Intervention(action, take_over)`
  (a person at a keyboard, docs/host.md): its own flag
  (`StepContext.expert_take_over`) decides each step: the expert acts at the
  steps it flags, the novice at the others (an expert that flags some answers
  and not others: an unflagged answer's simulated take-over ends after the
  next flag that is down);
* otherwise (the compiled loop, or a host expert answering an action alone):
  a *simulated* expert watching the novice's proposals, whose rule is a
  function of the state: it takes over when the novice's proposal is farther
  than β+ from its own action, ‖π̂(s) − π*(s)‖₂ > β+, and hands back once the
  distance is below β− (the rule of the distance oracle, read as the
  expert's judgement; Kelly et al. leave the human's rule to the human).

Either way the expert is watching at every step: HG-DAgger is an oracle gate
(the expert is queried, i.e. looks, at every live collection step).

The doubt estimate HG-DAgger learns for deployment (Kelly et al., Sec. III):
the ensemble's doubt d(s) = ‖C(s)‖₂, the spectral norm of the covariance of
the K members' actions at s, and the threshold τ = the mean doubt over the
last quarter of the logged intervention points (the states where the expert
took over), in the order they were logged (episode by episode, step by
step). It does not gate (the expert does); it is reported as the
diagnostics `doubt_threshold` and `interventions_logged`. Our reading where
the paper leaves a choice open: the covariance is the population covariance
of the members (divided by K), and the log keeps the last `log_size`
intervention points.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from tubedagger.loop.gates import (
    DistanceParams, Gate, GateScore, LoopSpec, StepContext, check_int_options, discrepancy)


def ensemble_doubt(member_actions: jax.Array) -> jax.Array:
    """‖C‖₂ (), the largest eigenvalue of the members' action covariance C (a, a), of member_actions (K, a)."""
    centred = member_actions - jnp.mean(member_actions, axis=0)
    covariance = centred.T @ centred / member_actions.shape[0]
    return jnp.linalg.eigvalsh(covariance)[-1]


@struct.dataclass(kw_only=True)
class HGParams(DistanceParams):
    """The simulated expert's (β−, β+) on ‖π̂ − π*‖₂ (a host expert's own flag overrides them); default
    (0.1, 0.5), the distance oracle's."""


@struct.dataclass(kw_only=True)
class HGState:
    """The log of intervention points' doubts: a ring of `log_size` values and how many were logged."""

    doubts: jax.Array
    """(log_size,) doubt at each logged intervention point, position count mod log_size."""
    count: jax.Array
    """() int32 intervention points logged so far."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class HGGate(Gate):
    """HG-DAgger's gate: the expert's decision (see the module docstring)."""

    name: ClassVar[str] = "hg"
    Params: ClassVar[type] = HGParams
    members: int = 5
    """K novices (their mean acts): the ensemble whose doubt HG-DAgger learns."""
    log_size: int = 4096

    def __post_init__(self):
        check_int_options(self, {"members": 2, "log_size": 4})

    @property
    def oracle(self) -> bool:
        return True

    def init(self, key, *, spec, buffer, obs_mean, obs_std):
        return HGState(doubts=jnp.zeros((self.log_size,), jnp.float32), count=jnp.zeros((), jnp.int32))

    def score(self, params, state, step_state, ctx: StepContext, *, spec: LoopSpec):
        distance = jnp.sqrt(discrepancy(ctx.novice_action, ctx.expert_action))
        if ctx.expert_take_over is None:
            return GateScore(enter=distance, leave=distance), step_state
        # The expert's own flag decides its step: up, enter = +inf (it acts); down, -inf (the novice acts). The
        # leave score -inf hands back after every flagged step, so the next step's flag decides that one.
        flag = jnp.asarray(ctx.expert_take_over, jnp.float32)
        no_flag = jnp.isnan(flag)
        enter = jnp.where(no_flag, distance, jnp.where(flag > 0.5, jnp.inf, -jnp.inf))
        return GateScore(enter=enter, leave=jnp.where(no_flag, distance, -jnp.inf)), step_state

    def observe(self, params, state: HGState, key, *, episodes, collect, buffer, spec, member_actions):
        doubts = jax.vmap(jax.vmap(lambda o: ensemble_doubt(member_actions(o))))(episodes.obs)  # (B, T)
        points = (episodes.switched & collect[:, None]).reshape(-1)
        position = state.count + jnp.cumsum(points) - 1
        index = jnp.where(points, position % self.log_size, self.log_size)  # not a point: dropped
        logged = state.doubts.at[index].set(doubts.reshape(-1).astype(jnp.float32), mode="drop")
        return HGState(doubts=logged, count=state.count + jnp.sum(points).astype(jnp.int32))

    def doubt_threshold(self, state: HGState) -> jax.Array:
        """τ (): the mean doubt of the last quarter (at least one) of the logged points; NaN before any."""
        slots = jnp.arange(self.log_size)
        kept = jnp.minimum(state.count, self.log_size)
        quarter = jnp.maximum((kept + 3) // 4, 1)
        age = (state.count - 1 - slots) % self.log_size  # how many points were logged after the slot's last one
        recent = (age < quarter) & (slots < kept)
        total = jnp.sum(jnp.where(recent, state.doubts, 0.0))
        return jnp.where(state.count > 0, total / jnp.maximum(jnp.sum(recent), 1), jnp.nan)

    def diagnostics(self, params, state: HGState):
        return {"doubt_threshold": self.doubt_threshold(state), "interventions_logged": state.count}
