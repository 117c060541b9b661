"""Aligners: which tube slice a state is compared with.

An aligner is a pair of pure functions in the Optax manner, carried through
an episode as per-step state:

    state = aligner.init()                                  # at an episode start
    s, state = aligner.align(tube, state, step, x)          # per step: slice index s, () int32

Three are registered by name (`ALIGNERS`, `make_aligner`; see
docs/alignment.md for the reasoning):

| name | slice at episode step t | per-step cost |
|---|---|---|
| `step` | t (the paper's) | 1 slice |
| `window` | the slice in [s_{t-1}, s_{t-1} + w] of least ratio (+ slack per step off the nominal advance; optionally >= t - max_lag) | w + 1 slices |
| `filter` | the mode of a discrete Bayes filter over the slice index (motion model: advance 0..w per step) | band slices |

Past the horizon every aligner keeps the tube's `horizon_rule`: under
"outside" a step t >= T gives index T (every state outside, as the step
aligner does); under "hold" indices stay <= T - 1. Aligners know tubes
and nothing else: a gate that queries a tube holds one.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, ClassVar, Mapping

import jax
import jax.numpy as jnp
from flax import struct

from tubedagger.tube.tube import Tube, slice_index


@struct.dataclass
class NoAlignState:
    """State of an aligner that keeps none."""


@struct.dataclass
class WindowState:
    """The window aligner's state: the previous step's slice (-1 before the first step)."""

    previous: jax.Array
    """() int32, s_{t-1}."""


@struct.dataclass
class FilterState:
    """The filter aligner's belief over the band of slices [offset, offset + band)."""

    offset: jax.Array
    """() int32, the first slice of the band."""
    log_belief: jax.Array
    """(band,) float32, log P(slice = offset + j | states so far), normalised."""


def _past(tube: Tube, step: jax.Array) -> jax.Array:
    """bool (): the step lies past the horizon under the "outside" rule (every state outside)."""
    return (tube.horizon_rule == "outside") & (jnp.asarray(step, jnp.int32) >= tube.horizon)


def slice_ratios(tube: Tube, indices: jax.Array, x: jax.Array) -> jax.Array:
    """||A_s (x - c_s)|| / r_s for each slice index s of `indices` (K,) (clamped to [0, T-1]), shape (K,)."""
    indices = jnp.clip(indices, 0, tube.horizon - 1)
    offset = x[None, :] - tube.center[indices]
    mapped = jnp.einsum("kij,kj->ki", tube.metric[indices], offset)
    return jnp.linalg.norm(mapped, axis=-1) / tube.radius[indices]


def _check_int(name: str, aligner: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"aligner {aligner!r}: {name} = {value!r}; allowed: an int >= {low}")


def _check_real(name: str, aligner: str, value, *, positive: bool) -> None:
    ok = not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value)
    ok = ok and (value > 0 if positive else value >= 0)
    if not ok:
        raise ValueError(f"aligner {aligner!r}: {name} = {value!r}; allowed: a finite number "
                         f"{'> 0' if positive else '>= 0'}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepAligner:
    """The paper's time alignment: compare the state at step t with slice t."""

    name: ClassVar[str] = "step"

    def init(self) -> NoAlignState:
        return NoAlignState()

    def align(self, tube: Tube, state: NoAlignState, step: jax.Array, x: jax.Array) -> tuple[jax.Array, NoAlignState]:
        """(slice index (), state) for the state x (dim,) at episode step `step` ()."""
        return step, state

    def current(self, tube: Tube, state: NoAlignState, step: jax.Array) -> jax.Array:
        """The slice the last `align` at `step` chose (int32 (), in [0, T - 1]; past an "outside" horizon: T)."""
        return slice_index(tube, step)


@dataclasses.dataclass(frozen=True, kw_only=True)
class WindowAligner:
    """Monotone window: s_t in [s_{t-1}, s_{t-1} + w] minimising ratio_s(x) + slack |s - (s_{t-1} + 1)|.

    The slice never goes back (an on-path state that is late stays with its
    slice; one that is early may run ahead by up to w per step). `slack` is
    the ratio one step away from the nominal advance costs: with 0 the pure
    minimum wins; with slack > 0 a slice must beat the nominal one by that
    much per step of offset, so on stretches where the tube's slices look
    alike (an upright pendulum) the alignment keeps the clock's pace instead
    of drifting. Starts at s_{-1} = -1: step 0 looks at slices [0, w - 1].

    A novice that stops on the path (nav2d's point mass at rest at its
    start) stays with its slice and is never judged out; `max_lag` bounds
    how late it may be: the window starts no earlier than t - max_lag.
    """

    name: ClassVar[str] = "window"
    w: int = 8
    """Largest advance per step (>= 1)."""
    slack: float = 0.0
    """Ratio charged per step of distance from the nominal advance s_{t-1} + 1 (>= 0)."""
    max_lag: int | None = None
    """Most steps the slice may trail the episode step (>= 0); None: unbounded."""

    def __post_init__(self):
        _check_int("w", self.name, self.w, 1)
        _check_real("slack", self.name, self.slack, positive=False)
        if self.max_lag is not None:
            _check_int("max_lag", self.name, self.max_lag, 0)

    def init(self) -> WindowState:
        return WindowState(previous=jnp.asarray(-1, jnp.int32))

    def align(self, tube: Tube, state: WindowState, step: jax.Array, x: jax.Array) -> tuple[jax.Array, WindowState]:
        """(slice index () int32, state) for the state x (dim,) at episode step `step` ()."""
        advance = jnp.arange(self.w + 1, dtype=jnp.int32)
        start = state.previous
        if self.max_lag is not None:
            start = jnp.maximum(start, jnp.asarray(step, jnp.int32) - self.max_lag)  # s_t >= t - max_lag
        candidates = jnp.clip(start + advance, 0, tube.horizon - 1)
        cost = slice_ratios(tube, candidates, x) + self.slack * jnp.abs(start + advance - state.previous - 1).astype(jnp.float32)
        chosen = candidates[jnp.argmin(cost)]  # argmin takes the first of ties: the least advance
        index = jnp.where(_past(tube, step), tube.horizon, chosen)
        return index, WindowState(previous=chosen)

    def current(self, tube: Tube, state: WindowState, step: jax.Array) -> jax.Array:
        """The slice the last `align` at `step` chose (int32 (), in [0, T - 1]; past an "outside" horizon: T)."""
        return jnp.where(_past(tube, step), tube.horizon, jnp.maximum(state.previous, 0)).astype(jnp.int32)


@dataclasses.dataclass(frozen=True, kw_only=True)
class FilterAligner:
    """A discrete Bayes (hidden Markov) filter over the slice index; the aligned slice is its mode.

    Hidden state: the slice s_t the expert would be at. Motion model: s_t =
    s_{t-1} + d with d in {0, ..., w} and P(d) proportional to
    exp(-(d - 1)^2 / (2 speed_std^2)) (the nominal pace 1, slower and faster
    ones less likely). Observation model: p(x | s) proportional to
    exp(-sharpness ratio_s(x)^2 / 2) (the tube slice as a level set of a
    Gaussian-like density: ratio 1 at its boundary; the default 6 is about
    the chi-square quantile q with P(chi2_4 <= q) = 0.8, so that exp(-sharpness
    ratio^2 / 2) is the density of a 4-dimensional Gaussian whose 80%
    region, the paper's gamma = 0.2, is the slice). The belief is kept
    exactly on a band of `band` consecutive slices that follows the mode
    (mass predicted outside the band is dropped and the rest renormalised):
    the exact grid filter a particle filter over the slice index would
    approximate, with no sampling noise and no random keys in the step.
    Starts with all mass on slice 0. Where the slices look alike the mode
    moves at the motion model's mean advance (`mean_advance`, 1.13 slices
    per step for the defaults).
    """

    name: ClassVar[str] = "filter"
    w: int = 4
    """Largest advance per step of the motion model (>= 1)."""
    band: int = 16
    """Slices the belief is kept on (>= w + 1; capped at the horizon)."""
    speed_std: float = 1.0
    """Spread of the motion model's advance around the nominal 1 (> 0), in slices per step."""
    sharpness: float = 6.0
    """Observation model's exp(-sharpness ratio^2 / 2) (> 0)."""

    def __post_init__(self):
        _check_int("w", self.name, self.w, 1)
        _check_int("band", self.name, self.band, 1)
        if self.band < self.w + 1:
            raise ValueError(f"aligner {self.name!r}: band = {self.band} < w + 1 = {self.w + 1}; "
                             "allowed: band >= w + 1 (the band must hold one step's advances)")
        _check_real("speed_std", self.name, self.speed_std, positive=True)
        _check_real("sharpness", self.name, self.sharpness, positive=True)

    def _log_motion(self) -> jax.Array:
        """(w + 1,) log P(d) for d = 0..w, normalised."""
        d = jnp.arange(self.w + 1, dtype=jnp.float32)
        logits = -0.5 * ((d - 1.0) / self.speed_std) ** 2
        return logits - jax.scipy.special.logsumexp(logits)

    @property
    def mean_advance(self) -> float:
        """E[d] of the motion model, slices per step."""
        return float(jnp.sum(jnp.exp(self._log_motion()) * jnp.arange(self.w + 1)))

    def init(self) -> FilterState:
        # The belief starts just before slice 0 (offset -1): the first prediction puts the nominal advance on 0.
        log_belief = jnp.full((self.band,), -jnp.inf, jnp.float32).at[0].set(0.0)
        return FilterState(offset=jnp.asarray(-1, jnp.int32), log_belief=log_belief)

    def align(self, tube: Tube, state: FilterState, step: jax.Array, x: jax.Array) -> tuple[jax.Array, FilterState]:
        """(slice index () int32, state) for the state x (dim,) at episode step `step` ()."""
        band, w = self.band, self.w
        # Predict in probability space (exp and log once per step, not per (slice, advance) pair):
        # p(offset + j) = sum_d P(d) b(offset + j - d), j = 0..band + w - 1, a full convolution.
        belief = jnp.exp(state.log_belief - jnp.max(state.log_belief))
        predicted = jnp.convolve(belief, jnp.exp(self._log_motion()), mode="full")  # (band + w,)
        # Slices past the horizon do not exist: fold their mass onto the last slice.
        slices = state.offset + jnp.arange(band + w)
        last = tube.horizon - 1
        over = jnp.sum(jnp.where(slices >= last, predicted, 0.0))
        predicted = jnp.where(slices < last, predicted, jnp.where(slices == last, over, 0.0))
        # Move the band so the predicted mode sits in its first half (never backwards, at most w per step).
        shift = jnp.clip(jnp.argmax(predicted) - band // 2, 0, w)
        shift = jnp.minimum(shift, jnp.maximum(last - (state.offset + band - 1), 0))
        kept = jax.lax.dynamic_slice(predicted, (shift,), (band,))
        offset = state.offset + shift
        indices = offset + jnp.arange(band)
        valid = (indices >= 0) & (indices <= last)
        log_like = -0.5 * self.sharpness * slice_ratios(tube, indices, x) ** 2
        # log of the prior; 0 where the prediction underflowed or the slice does not exist
        posterior = jnp.where(valid & (kept > 0), jnp.log(jnp.where(kept > 0, kept, 1.0)) + log_like, -jnp.inf)
        posterior = posterior - jax.scipy.special.logsumexp(posterior)
        chosen = jnp.clip(offset + jnp.argmax(posterior), 0, last).astype(jnp.int32)
        index = jnp.where(_past(tube, step), tube.horizon, chosen)
        return index, FilterState(offset=offset.astype(jnp.int32), log_belief=posterior)

    def current(self, tube: Tube, state: FilterState, step: jax.Array) -> jax.Array:
        """The slice the last `align` at `step` chose (int32 (), in [0, T - 1]; past an "outside" horizon: T)."""
        chosen = jnp.clip(state.offset + jnp.argmax(state.log_belief), 0, tube.horizon - 1)
        return jnp.where(_past(tube, step), tube.horizon, chosen).astype(jnp.int32)


ALIGNERS: dict[str, type] = {cls.name: cls for cls in (StepAligner, WindowAligner, FilterAligner)}
"""Every aligner by name, in the order of the docs."""


def aligner_options(name: str) -> tuple[str, ...]:
    """The parameter names of the aligner `name` (its dataclass fields)."""
    return tuple(f.name for f in dataclasses.fields(ALIGNERS[name]))


def make_aligner(spec: Any) -> Any:
    """An aligner from a name ("window"), a table ({"name": "window", "w": 8, "slack": 0.1}) or an aligner.

    Raises ValueError for an unknown name (listing the registered ones), a
    parameter the aligner does not have (listing its own) or a bad value.
    """
    if isinstance(spec, tuple(ALIGNERS.values())):
        return spec
    if isinstance(spec, str):
        name, values = spec, {}
    elif isinstance(spec, Mapping):
        values = dict(spec)
        name = values.pop("name", None)
        if name is None:
            raise ValueError(f"aligner table {dict(spec)!r} lacks 'name'; allowed names: {', '.join(ALIGNERS)}")
    else:
        raise ValueError(f"aligner = {spec!r}; allowed: a name ({', '.join(ALIGNERS)}), a table with 'name' and "
                         "the aligner's parameters, or an aligner object")
    if not isinstance(name, str) or name not in ALIGNERS:
        raise ValueError(f"unknown aligner {name!r}; allowed: {', '.join(ALIGNERS)}")
    allowed = aligner_options(name)
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise ValueError(f"aligner {name!r} has no parameter {unknown[0]!r}; allowed: {', '.join(allowed) or 'none'}")
    return ALIGNERS[name](**values)


def aligner_spec(aligner: Any) -> dict:
    """The canonical table of an aligner: {"name": ..., every parameter}; `make_aligner` inverts it."""
    aligner = make_aligner(aligner)
    return {"name": aligner.name, **dataclasses.asdict(aligner)}


def parse_aligner(text: str) -> dict:
    """The table of a command-line aligner: "window" or "window:w=8,slack=0.05" -> {"name": "window", ...}.

    Values are read as ints where they are integers, else floats; the result goes through
    `make_aligner`, so unknown names, parameters and bad values raise ValueError naming them.
    """
    name, _, rest = str(text).partition(":")
    spec: dict[str, Any] = {"name": name.strip()}
    for item in filter(None, (part.strip() for part in rest.split(","))):
        key, equals, value = item.partition("=")
        if not equals or not key.strip():
            raise ValueError(f"aligner {text!r}: {item!r} is not name=value; allowed: NAME or "
                             "NAME:param=value,... (e.g. window:w=8,slack=0.05)")
        try:
            number: Any = int(value)
        except ValueError:
            try:
                number = float(value)
            except ValueError:
                raise ValueError(f"aligner {text!r}: {key.strip()} = {value!r}; allowed: a number") from None
        spec[key.strip()] = number
    return aligner_spec(spec)
