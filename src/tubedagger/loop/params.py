"""Traced parameters: the vmappable floats of a run, each gate's own and the loop's.

Every parameter type is a `flax.struct` dataclass whose fields are () float
arrays, or (B,) for a grid that `jax.vmap` runs as one program. A type
states the allowed range of each field (`RANGES`) and which fields must be
ordered (`ORDERED`, e.g. β− ≤ β+); constructing it from concrete values
checks them and raises a ValueError naming the bad value and the allowed
range. Inside jit/vmap, where JAX rebuilds the pytree from tracers, nothing
is checked.

    @struct.dataclass(kw_only=True)
    class MyParams(Params):
        RANGES: ClassVar = {"beta_plus": (0.0, inf)}
        beta_plus: jax.Array | float = 0.5

`RunParams` bundles a gate's parameters with the loop's (`LoopParams`: σ);
it is what `run(key, params)` takes.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tubedagger.loop.config import DEFAULT_SIGMA

INF = math.inf


def _concrete(value) -> np.ndarray | None:
    """`value` as a float array, or None while JAX rebuilds the pytree from tracers or placeholders."""
    if isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None


def _check_type(owner: str, name: str, value) -> None:
    if isinstance(value, (bool, np.bool_)) or isinstance(value, (str, bytes)):
        raise ValueError(f"{owner}.{name} = {value!r}; allowed: a real number")
    if isinstance(value, (numbers.Number, np.ndarray, jax.Array)):
        return
    if isinstance(value, (list, tuple)) and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value):
        return
    raise ValueError(f"{owner}.{name} = {value!r}; allowed: a real number")


class Params:
    """Base of the traced parameter types (see the module docstring)."""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {}
    """field -> (low, high), both inclusive; NaN and ±inf are never allowed (a value must be finite)."""
    ORDERED: ClassVar[tuple[tuple[str, str], ...]] = ()
    """(a, b) pairs with a <= b required."""

    def __post_init__(self):
        owner = type(self).__name__
        raw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values = {name: _concrete(v) for name, v in raw.items()}
        if any(v is None for v in values.values()):
            return
        for name, value in raw.items():
            _check_type(owner, name, value)
        for name, value in values.items():
            low, high = self.RANGES.get(name, (-INF, INF))
            bad = ~np.isfinite(value) | (value < low) | (value > high)  # inf is no threshold: never reached
            if bad.any():
                shown = value.flat[int(np.argmax(bad.reshape(-1)))]
                finite = ", finite" if np.isinf(shown) else ""
                raise ValueError(f"{owner}.{name} = {shown:g}; allowed: {_range_text(name, low, high)}{finite}")
        for a, b in self.ORDERED:
            lo, hi = values[a], values[b]
            bad = np.broadcast_to(lo > hi, np.broadcast_shapes(lo.shape, hi.shape))
            if bad.any():
                i = tuple(int(j) for j in np.argwhere(bad)[0])
                raise ValueError(f"{owner}: {a} = {np.broadcast_to(lo, bad.shape)[i]:g} > {b} = "
                                 f"{np.broadcast_to(hi, bad.shape)[i]:g}{list(i) if i else ''}; allowed: {a} <= {b}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def as_arrays(self):
        """The same values as float32 arrays (what `run` traces)."""
        return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float32), self)

    def to_dict(self) -> dict[str, float]:
        """{field: float} of a concrete, unbatched parameter set (for results and cell ids)."""
        return {name: float(np.asarray(getattr(self, name))) for name in self.field_names()}


def _range_text(name: str, low: float, high: float) -> str:
    if high == INF:
        return f"{name} >= {low:g}" if low > -INF else f"{name} a finite number or ±inf"
    return f"{low:g} <= {name} <= {high:g}"


def stack(items: list) -> Any:
    """Stack parameter sets (pytrees of one type) into one with a leading (len(items),) axis, for vmap."""
    if not items:
        raise ValueError("stack got an empty list; pass at least one parameter set")
    return jax.tree_util.tree_map(lambda *v: jnp.stack([jnp.asarray(x, jnp.float32) for x in v]), *items)


@struct.dataclass(kw_only=True)
class EmptyParams(Params):
    """The parameters of a gate that has none (BC)."""


@struct.dataclass(kw_only=True)
class LoopParams(Params):
    """Loop-level floats of Algorithm 1, shared by every gate."""

    RANGES: ClassVar = {"sigma": (0.0, INF)}
    sigma: jax.Array | float = DEFAULT_SIGMA
    """σ ≥ 0: std of the Gaussian noise on executed expert actions, ã ~ N(a*, σ²I)."""


@struct.dataclass(kw_only=True)
class RunParams:
    """Everything `run(key, params)` traces: the gate's parameters and the loop's."""

    gate: Any
    """The gate's own `Params` (e.g. `TubeParams`)."""
    loop: LoopParams = LoopParams()

    def as_arrays(self) -> "RunParams":
        return RunParams(gate=self.gate.as_arrays(), loop=self.loop.as_arrays())
