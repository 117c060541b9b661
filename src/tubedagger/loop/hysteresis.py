"""The mode logic of Algorithm 1, one pure step at a time.

Per step t, with mode m_t ∈ {autonomous, supervisor} at the start of the step:

    expert acts   e_t     = (m_t = supervisor) or (enter_t > enter_threshold)
    next mode     m_{t+1} = supervisor  iff  e_t and not (leave_t < leave_threshold)

So the expert acts on the step at which the score first exceeds β+ and on
every supervised step, including the one at which the score falls below β−
(it is checked after the expert action, as in Algorithm 1). With
`leave == enter` and thresholds (β+, β−) this is the paper's hysteresis;
gates with a separate hand-back score (LazyDAgger's measured discrepancy)
can hand back on the very step they took over. A leave threshold of +inf
hands back after every expert step: no memory (SafeDAgger, DAgger).

A context switch is a novice → expert hand-over: the expert acts at t but
did not act at t − 1 (at t = 0 the previous actor is the novice, as every
episode starts autonomous).

Jittable, vmappable, and plain enough to drive from a host-side Python loop.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass(kw_only=True)
class ModeState:
    """Mode at the start of a step (bool () arrays, or batched)."""

    supervised: jax.Array
    """Mode = supervisor."""
    expert_acted: jax.Array
    """The expert acted on the previous step (for counting hand-overs)."""


def mode_init(shape: tuple[int, ...] = ()) -> ModeState:
    """Episode start: autonomous, the novice 'acted last'."""
    return ModeState(supervised=jnp.zeros(shape, bool), expert_acted=jnp.zeros(shape, bool))


@struct.dataclass(kw_only=True)
class ModeOutput:
    """What one step of the mode logic decided (bool, same shape as the scores)."""

    expert_acts: jax.Array
    """The expert acts (and is labelled) at this step."""
    switched: jax.Array
    """A novice → expert hand-over happens at this step."""


def mode_step(state: ModeState, enter: jax.Array, leave: jax.Array, *,
              enter_threshold: jax.Array, leave_threshold: jax.Array) -> tuple[ModeState, ModeOutput]:
    """One step of Algorithm 1's mode logic (see module docstring); returns (next state, output).

    A NaN score is maximal doubt: a NaN enter score takes over (written as
    not(enter <= threshold), which is true for NaN) and a NaN leave score
    never hands back (leave < threshold is false for NaN). A gate must fail
    towards the expert.
    """
    expert_acts = state.supervised | ~(enter <= enter_threshold)
    next_supervised = expert_acts & ~(leave < leave_threshold)
    switched = expert_acts & ~state.expert_acted
    return (ModeState(supervised=next_supervised, expert_acted=expert_acts),
            ModeOutput(expert_acts=expert_acts, switched=switched))
