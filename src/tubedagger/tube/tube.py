"""The reach-tube data type and its per-step queries.

A tube is a sequence over time steps s = 0..T-1 of ellipsoids

    E_s = { x : ||A_s (x - c_s)||_2 <= r_s }

in the tube's n-dimensional coordinates (an env's observations, or
observations + actions, or an ODE's state; see `tube.systems`), with centre c_s (n,), metric A_s (n, n) and radius r_s > 0. By convention
the metric is stored as a symmetric positive definite matrix (a PCA metric
A = V diag(1/sigma) V^T is one; any ellipsoid has such a representation,
since ||A y|| only depends on A^T A). An identity metric makes E_s a ball.

Every query here is jittable and vmappable over steps and states; only
`validate_tube` runs on the host.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaln

COORDINATES = ("observation", "observation+action", "state")
"""What a tube's x can be (`Tube.coordinates`); the tube gate computes the same quantity from the loop."""
ENV_COORDINATES = {"obs": "observation", "obs+action": "observation+action", "state": "state"}
"""An env tube's space (the sweep's tube variant, a recorded tube's "coordinates") -> its `Tube.coordinates`."""
SPACE_OF = {coordinates: space for space, coordinates in ENV_COORDINATES.items()}
"""`Tube.coordinates` -> the env tube's space ("obs", "obs+action", "state")."""
HORIZON_RULES = ("hold", "outside")
"""What a step past the horizon means: "hold" reuses the last slice, "outside"
puts every state outside the tube (ratio +inf)."""


@functools.partial(jax.tree_util.register_dataclass, data_fields=["t", "center", "metric", "radius"],
                   meta_fields=["horizon_rule", "coordinates"])
@dataclasses.dataclass(frozen=True, kw_only=True)
class Tube:
    """A reach-tube: T ellipsoids over time, see the module docstring.

    Attributes:
      t: (T,) float32, the time in seconds of each step.
      center: (T, n) float32, the centres c_s.
      metric: (T, n, n) float32, the symmetric positive definite metrics A_s.
      radius: (T,) float32, the radii r_s > 0.
      horizon_rule: static; one of HORIZON_RULES.
      coordinates: static; what x is: "observation", "observation+action", "state" (an env's physical
        state (q, qd), or an ODE's), or None (not recorded: a gate infers observation or
        observation + action from the dimension).

    Construction checks nothing (JAX rebuilds pytrees from placeholders);
    call `validate_tube` on tubes from outside.
    """

    t: jax.Array
    center: jax.Array
    metric: jax.Array
    radius: jax.Array
    horizon_rule: str = "hold"
    coordinates: str | None = None

    def replace(self, **changes) -> "Tube":
        """A copy with `changes` (field=value) applied."""
        return dataclasses.replace(self, **changes)

    @property
    def horizon(self) -> int:
        """T, the number of steps (slices)."""
        return self.center.shape[0]

    @property
    def dim(self) -> int:
        """n, the dimension of the state space."""
        return self.center.shape[-1]


def ball_tube(t, center, radius, *, horizon_rule: str = "hold") -> Tube:
    """A tube of balls: times t (T,), centres (T, n), radius () or (T,); identity metrics."""
    center = jnp.asarray(center, jnp.float32)
    horizon, dim = center.shape
    return Tube(
        t=jnp.asarray(t, jnp.float32),
        center=center,
        metric=jnp.broadcast_to(jnp.eye(dim, dtype=jnp.float32), (horizon, dim, dim)),
        radius=jnp.broadcast_to(jnp.asarray(radius, jnp.float32), (horizon,)),
        horizon_rule=horizon_rule,
    )


def slice_index(tube: Tube, step) -> jax.Array:
    """The slice used at `step` (an int or () int array), an int32 ().

    Negative steps clamp to 0. Past the horizon, "hold" gives T - 1 and
    "outside" gives T: not a valid index, it marks "every state outside".
    (JAX clamps out-of-range gathers, so indexing with it still reads the
    last slice rather than failing; use `ratio`/`contains` for the rule.)
    """
    step = jnp.asarray(step, jnp.int32)
    last = tube.horizon - 1 if tube.horizon_rule == "hold" else tube.horizon
    return jnp.clip(step, 0, last).astype(jnp.int32)


def ratio(tube: Tube, step, x: jax.Array) -> jax.Array:
    """||A_s (x - c_s)|| / r_s, shape (), for a state x (n,) at `step`.

    <= 1 inside the slice. With horizon_rule "outside" it is +inf past the
    horizon. vmap over step and/or x for batches.
    """
    index = slice_index(tube, step)
    past = index >= tube.horizon
    index = jnp.minimum(index, tube.horizon - 1)
    offset = jnp.asarray(x) - tube.center[index]
    value = jnp.linalg.norm(tube.metric[index] @ offset) / tube.radius[index]
    return jnp.where(past, jnp.inf, value)


def contains(tube: Tube, step, x: jax.Array) -> jax.Array:
    """Whether the state x (n,) lies in the slice at `step` (boundary included), bool ()."""
    return ratio(tube, step, x) <= 1.0


def log_volume(tube: Tube) -> jax.Array:
    """Natural log of each slice's volume, shape (T,).

    log(unit ball) + n log r - log|det A|, from log-determinants so a
    high-dimensional tube neither under- nor overflows.
    """
    n = tube.dim
    log_unit_ball = 0.5 * n * math.log(math.pi) - gammaln(0.5 * n + 1.0)
    _, logabsdet = jnp.linalg.slogdet(tube.metric)
    return log_unit_ball + n * jnp.log(tube.radius) - logabsdet


def volume(tube: Tube) -> jax.Array:
    """Each slice's volume pi^(n/2) / Gamma(n/2 + 1) * r^n / |det A|, shape (T,).

    Under- or overflows float32 for large n; prefer `log_volume` there.
    """
    return jnp.exp(log_volume(tube))


def _fail(message: str) -> None:
    raise ValueError(message)


def _check_shapes(t, center, metric, radius) -> None:
    if center.ndim != 2 or center.shape[0] < 1 or center.shape[1] < 1:
        _fail(f"tube.center has shape {center.shape}; expected (T, n) with T >= 1 and n >= 1")
    horizon, dim = center.shape
    expected = {"t": (horizon,), "metric": (horizon, dim, dim), "radius": (horizon,)}
    for name, array in (("t", t), ("metric", metric), ("radius", radius)):
        if array.shape != expected[name]:
            _fail(f"tube.{name} has shape {array.shape}; expected {expected[name]} (T={horizon}, n={dim} from tube.center)")


def _check_values(arrays: dict[str, np.ndarray]) -> None:
    for name, array in arrays.items():
        if not np.issubdtype(array.dtype, np.floating):
            _fail(f"tube.{name} has dtype {array.dtype}; expected a float dtype (float32)")
        bad = np.argwhere(~np.isfinite(array))
        if bad.size:
            where = tuple(int(i) for i in bad[0])
            _fail(f"tube.{name}{list(where)} = {array[where]}; all values must be finite")
    radius = arrays["radius"]
    bad = np.flatnonzero(~(radius > 0))
    if bad.size:
        _fail(f"tube.radius[{bad[0]}] = {radius[bad[0]]}; radii must be > 0")


def _check_metrics(metric: np.ndarray, *, rtol: float) -> None:
    metric = metric.astype(np.float64)
    scale = np.max(np.abs(metric), axis=(1, 2))
    asymmetry = np.max(np.abs(metric - np.swapaxes(metric, 1, 2)), axis=(1, 2))
    # float32 storage of a symmetric product can differ in the last bits.
    bad = np.flatnonzero(asymmetry > 1e-5 * scale)
    if bad.size:
        s = bad[0]
        _fail(f"tube.metric[{s}] is not symmetric (max |A - A^T| = {asymmetry[s]:.3g}, max |A| = {scale[s]:.3g}); "
              "metrics are stored as symmetric positive definite matrices")
    eigenvalues = np.linalg.eigvalsh(0.5 * (metric + np.swapaxes(metric, 1, 2)))
    smallest, largest = eigenvalues[:, 0], eigenvalues[:, -1]
    bad = np.flatnonzero(~(smallest > rtol * np.abs(largest)) | ~(largest > 0))
    if bad.size:
        s = bad[0]
        _fail(f"tube.metric[{s}] is not positive definite: eigenvalues in [{smallest[s]:.3g}, {largest[s]:.3g}]; "
              f"the smallest must exceed {rtol:g} * the largest")


def validate_tube(tube: Tube, *, rtol: float = 1e-6) -> None:
    """Raise ValueError unless `tube` is well-formed; runs on the host (not jittable).

    Checks: horizon_rule in HORIZON_RULES; shapes t (T,), center (T, n),
    metric (T, n, n), radius (T,) with T, n >= 1; float dtypes; every value
    finite; radii > 0; each metric symmetric (to float32 rounding) and
    positive definite, its smallest eigenvalue above `rtol` times its
    largest (a condition number below 1/rtol).
    """
    if tube.horizon_rule not in HORIZON_RULES:
        _fail(f"tube.horizon_rule = {tube.horizon_rule!r}; allowed: {', '.join(map(repr, HORIZON_RULES))}")
    arrays = {name: np.asarray(getattr(tube, name)) for name in ("t", "center", "metric", "radius")}
    _check_shapes(**arrays)
    _check_values(arrays)
    _check_metrics(arrays["metric"], rtol=rtol)
