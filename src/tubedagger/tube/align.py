"""Aligners: which tube slice a state is compared with.

An aligner is a pair of pure functions in the Optax manner, carried through
an episode as per-step state:

    state = aligner.init()                                  # at an episode start
    s, state = aligner.align(tube, state, step, x)          # per step: slice index s, ()

`StepAligner` is the paper's choice (slice = episode step). Aligners know
tubes and nothing else: a gate that queries a tube holds one.
"""

from __future__ import annotations

import dataclasses

import jax
from flax import struct

from tubedagger.tube.tube import Tube


@struct.dataclass
class NoAlignState:
    """State of an aligner that keeps none."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepAligner:
    """The paper's time alignment: compare the state at step t with slice t."""

    name = "step"

    def init(self) -> NoAlignState:
        return NoAlignState()

    def align(self, tube: Tube, state: NoAlignState, step: jax.Array, x: jax.Array) -> tuple[jax.Array, NoAlignState]:
        """(slice index (), state) for the state x (dim,) at episode step `step` ()."""
        return step, state
