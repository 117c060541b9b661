"""GoTube-style stochastic reach-tube construction (Gruenbacher et al. 2022).

Given a `ClosedLoop` x0 (n,) -> y (T, m), an initial set and (gamma, mu):

1. Draw initial states from the initial set (`GoTubeConfig.initial_set`):
   "sphere" |x0 - c0| = r0 uniformly (normalised Gaussian vectors, GoTube's
   set), "ball" |x0 - c0| <= r0 uniformly in its volume, or "reset": i.i.d.
   draws from the system's own reset distribution (an env's `reset`, the
   start states the interactive loop meets).
2. A probe batch (c0 itself in row 0) fixes, per step t, the centre c_t
   (the nominal trajectory from c0, or the probe's mean) and the metric A_t
   (see `METRICS`). A joint statement's scale s_t comes from a calibration
   batch of its own (the (1 - gamma)-quantile of its |A_t (y_t - c_t)| per
   step; `joint_scale` "probe": the probe's largest, which is 1 for the PCA
   metric by construction). Then fixed-size batches
   of fresh draws are rolled out (vmapped, or one after another for a
   `ClosedLoop.sequential` system) and counted; they are
   independent of c_t, A_t and s_t, which the order-statistics argument
   needs.
3. Batches are added until the bound reaches its target, or until
   `max_samples` (then a CoverageWarning states the bound reached).

Statements (`GoTubeConfig.statement`):

* "joint" (default): a fresh trajectory lies inside every slice at once.
  Each counted sample i gets one score S_i = max_t d_t(x_i) / s_t, its
  largest distance over the whole trajectory, each step's distance
  normalised by the calibrated scale (conformal prediction over time series
  does the same). With S* the order statistic of the N scores that the
  claim needs (below), the radii are r_t = mu * S* * s_t, so {S <= S*} is
  exactly "inside every slice".
* "per-step": a fresh trajectory's y_t lies in slice t, for each t on its
  own: r_t = mu * the order statistic of d_t(x_i). For all steps at once
  only the union bound 1 - T gamma follows, vacuous at long horizons.

Which order statistic (`GoTubeConfig.quantile`, `tube.order`): "claim" (the
default) takes the k-th smallest, k the smallest index with
P(Binomial(N, 1 - gamma) >= k) <= delta (the 438th of 512 at gamma 0.2,
delta 1e-3); "max" the largest. Both carry the same claim; "max" is wider
than it needs (it covers ~1 - 1/N). Every tube also reports the per-step
radii from the same counted samples (`TubeReport.per_step_radius`) and
what the joint statement costs over them (`joint_inflation`).

Bounds (`GoTubeConfig.bound`):

* "order" (default; distribution-free): the N counted scores are i.i.d.
  draws from the initial set pushed through the closed loop, so the
  probability that a fresh score exceeds their k-th smallest is > gamma
  with probability P(Binomial(N, 1 - gamma) >= k) (at least k of the N
  draws fall below the (1 - gamma)-quantile; (1 - gamma)^N for the
  maximum). The tube then holds a fresh trajectory from the same initial
  set (at every step, or at step t) with probability >= 1 - gamma, at
  confidence 1 - that probability (<= delta); N is the smallest whole
  number of batches with (1 - gamma)^N <= delta. It needs no derivatives
  and holds for any initial set, any system (terminations, contact).
* "lipschitz" (GoTube's; HEURISTIC, see below): around each sample x a
  stochastic Lipschitz cap of radius r_x on the sphere, inside which
  |A_t(y_t - c_t)| <= mu * mbar_t: r_x = 2 (mu mbar - d) / (lam + sqrt(lam^2
  + 4 dlam (mu mbar - d))), the numerically stable form of the root of
  dlam r^2 + lam r = mu mbar - d (the textbook form cancels to 0/0 for
  linear systems, dlam = 0, and never terminates). lam is the local
  stretching sigma_max(A_t dy_t/dx0) (exact, from forward-mode or
  variational Jacobians), dlam the largest difference quotient |lam_i -
  lam_j| / |x_i - x_j| over disjoint random sample pairs. A cap covers the
  fraction I_{sin^2 theta}((n-1)/2, 1/2) / 2 of the sphere (theta its
  angular radius, the regularised incomplete beta function), and the
  coverage bound is sqrt(1 - gamma) * (1 - prod_x (1 - cap_x)) as in GoTube;
  for the joint statement each sample's cap is the smallest over its steps.
  It is offered only where its assumptions can hold: sphere starts of a
  flow (an ODE, `ClosedLoop.flow`), whose images of the sphere bound the
  images of the ball. It is a heuristic even there: dlam is the largest
  observed quotient, a lower estimate of the true Lipschitz constant of
  lam with no stated confidence (GoTube fits an extreme-value quantile with
  a KS margin instead), so the coverage it reports carries no probability
  statement. Its samples are i.i.d. on the sphere all the same, so the
  order argument gives its per-step tube the confidence 1 - (1 - gamma)^N
  for sphere starts (`TubeReport.order_confidence`).

All jitted functions have fixed shapes (batch, horizon), so they compile
once per tube, whatever the horizon or the number of batches
(`TubeReport.compilations` counts the traces); the metric, the caps and the
bounds are computed on the host in float64 (numpy/scipy), which costs less
than compiling them.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.tube import config, order
from tubedagger.tube.config import GoTubeConfig
from tubedagger.tube.systems import ClosedLoop
from tubedagger.tube.tube import Tube

METRICS, CENTERS = config.METRICS, config.CENTERS
CALIBRATION_STREAM = 0x63616C
"""fold_in constant of the joint statement's calibration batch ("cal"): no probe's or counted batch's keys."""
CALIBRATION = -1
"""`sample`'s batch index of the calibration batch: batch 0 of the key folded with CALIBRATION_STREAM."""


class CoverageWarning(UserWarning):
    """The sample budget ran out before the bound reached its target."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeReport:
    """What a tube computation did; `tube_metadata` stores it in the tube file."""

    samples: int
    """Samples the bounds count (whole batches); the probe batch that fixed the metric comes on top."""
    batches: int
    coverage: np.ndarray
    """(T,) the bound reached per step: the order confidence 1 - (1 - gamma)^N, or
    GoTube's Lipschitz coverage (one value for every step under the joint statement)."""
    converged: bool
    """True when the bound reached `GoTubeConfig.target` at every step."""
    target: float
    """The value the bound had to reach."""
    statement: str
    """"joint" or "per-step"."""
    initial_set: str
    """The initial-set kind the samples were drawn from."""
    bound: str
    order_confidence: float
    """1 - order_miss: the confidence of the order-statistics claim the tube supports (for a Lipschitz
    tube: of its per-step claim from the sphere). Rounds to 1.0 for large N: say it with `order_miss`."""
    order_miss: float
    """P(Binomial(N, 1 - gamma) >= order_rank), exact: the claim fails with at most this probability."""
    order_rank: int
    """k: the radius comes from the k-th smallest of the N counted scores (k = N: the largest)."""
    quantile: str
    """The quantile rule ("claim" or "max", `tube.order`)."""
    delta: float
    joint_quantile: float | None
    """Joint statement: S_(k), the k-th smallest normalised score (radius_t = mu * S_(k) * scale_t)."""
    scale: np.ndarray
    """(T,) the per-step scale s_t that normalises the joint scores (the calibration batch's (1 -
    gamma)-quantile, or the probe's largest distance; see `GoTubeConfig.joint_scale`)."""
    joint_scale: str | None
    """Joint statement: where s_t came from ("calibrated" or "probe"); None otherwise."""
    per_step_radius: np.ndarray
    """(T,) the radii the per-step statement would have from the same counted samples (mu * the k-th smallest
    d_t per slice): what a gate that asks the per-step question can use."""
    joint_inflation: tuple[float, float]
    """(median, max) over slices of radius / per_step_radius: what the joint statement costs (1 per step)."""
    rollouts: int
    """Closed-loop rollouts run (probe, calibration and counted batches): each costs `horizon` expert calls."""
    farthest: np.ndarray
    """(T, m) the sample output farthest from the centre (in the metric) per step."""
    compilations: int
    """Traces of the jitted functions (constant in horizon and batches)."""
    seconds: float

    @property
    def min_coverage(self) -> float:
        return float(np.min(self.coverage))

    gamma: float
    """The allowed miss probability of the statement."""

    @property
    def probability(self) -> float:
        """1 - gamma, the probability the tube's statement is about."""
        return 1.0 - self.gamma

    def __repr__(self) -> str:
        # Scalars and the arrays' shapes: the (T,) and (T, m) arrays themselves are for code, not for print().
        return (f"TubeReport({self.statement}, {self.bound} bound from {self.initial_set}, "
                f"{'converged' if self.converged else 'NOT converged'}: bound {self.min_coverage:.4g} "
                f"(target {self.target:.4g}), gamma {self.gamma:g}, {self.samples} samples in {self.batches} "
                f"batches, {self.coverage.shape[0]} steps, farthest {tuple(self.farthest.shape)}, "
                f"{self.seconds:.1f} s)")

    def claim(self) -> str:
        """One sentence: what this tube can honestly claim."""
        where = config.start_words(self.initial_set)
        inside = "inside every slice" if self.statement == "joint" else "inside slice t (each step on its own)"
        at = order.confidence_words(self.order_miss)
        if self.bound == "order":
            return (f"P(a fresh trajectory from {where} lies {inside}) >= {self.probability:.4g} at confidence "
                    f"{at} (radius: {order.rank_words(self.order_rank, self.samples, self.gamma, self.delta, self.quantile)})")
        return (f"heuristic: GoTube's Lipschitz coverage {self.min_coverage:.4g} (target {self.target:.4g}) "
                f"for trajectories from {where} {inside}, with no stated confidence; order statistics give "
                f"the per-step claim P >= {self.probability:.4g} at confidence {at}")


def _telling_apart(a: float, b: float) -> tuple[str, str]:
    """`a` and `b` with the fewest decimals (4 to 12) at which they print differently: 0.99998 (0.99999)."""
    for digits in range(4, 13):
        left, right = f"{a:.{digits}f}", f"{b:.{digits}f}"
        if left != right:
            return left, right
    return left, right


def measure_words(bound: str, gamma: float) -> str:
    """What a tube's progress value measures: 'confidence of the claim P >= 0.8' for the order-statistic bound
    (the value is a confidence, not a share of trajectories), 'Lipschitz coverage' for GoTube's bound."""
    return f"confidence of the claim P >= {1.0 - gamma:.4g}" if bound == "order" else "Lipschitz coverage"


def bound_words(bound: str, reached: float, target: float, gamma: float) -> str:
    """What the bound reached, against what it needed, in words that keep probability and confidence apart.

    'order': 'confidence 0.99982 (needed 0.99990) of the claim P >= 0.8'; 'lipschitz': 'Lipschitz coverage
    0.9812 (target 0.9990)'. Enough digits to see the gap.
    """
    got, needed = _telling_apart(reached, target)
    if bound == "order":
        return f"confidence {got} (needed {needed}) of the claim P >= {1.0 - gamma:.4g}"
    return f"Lipschitz coverage {got} (target {needed})"


def sample_sphere(key: jax.Array, num: int, dim: int) -> jax.Array:
    """(num, dim) points uniform on the unit sphere in R^dim (normalised Gaussians)."""
    g = jax.random.normal(key, (num, dim))
    return g / jnp.linalg.norm(g, axis=-1, keepdims=True)


def sample_ball(key: jax.Array, num: int, dim: int) -> jax.Array:
    """(num, dim) points uniform in the unit ball of R^dim: sphere points at radius U^(1/dim)."""
    direction_key, radius_key = jax.random.split(key)
    radius = jax.random.uniform(radius_key, (num, 1)) ** (1.0 / dim)
    return radius * sample_sphere(direction_key, num, dim)


def initial_states(system: ClosedLoop, kind: str, radius: float, key: jax.Array, num: int) -> jax.Array:
    """(num, n) i.i.d. initial states of `system` on the "sphere" or in the "ball" (jittable, static num).

    Reset starts are not states but draws of the system's own reset (see
    `initial_trajectories`).
    """
    c0 = jnp.asarray(system.center0)
    if kind == "sphere":
        return c0 + radius * sample_sphere(key, num, system.state_dim)
    if kind == "ball":
        return c0 + radius * sample_ball(key, num, system.state_dim)
    raise ValueError(f"initial set {kind!r} has no state sampler; allowed: sphere, ball")


def initial_trajectories(system: ClosedLoop, kind: str, radius: float, key: jax.Array, num: int) -> jax.Array:
    """(num, T, m) trajectories of `num` i.i.d. starts from the initial set `kind` (jittable, static num)."""
    if kind == "reset":
        if system.reset_trajectory is None:
            raise ValueError(f"initial set 'reset': system {system.name!r} has no reset distribution; "
                             f"allowed for it: {', '.join(system.initial_sets)}")
        keys = jax.random.split(key, num)
        return system.map_starts(system.reset_trajectory, (keys, jnp.zeros(num, bool)))
    return system.map_starts(system.trajectory, initial_states(system, kind, radius, key, num))


def _axes_metric(axes: np.ndarray, widths: np.ndarray, floor: float) -> np.ndarray:
    """A = V diag(1 / w) V^T for orthonormal columns V (..., m, m) and widths (..., m), floored."""
    largest = np.max(widths, axis=-1, keepdims=True)
    widths = np.maximum(widths, np.maximum(floor * largest, 1e-12))
    return np.einsum("...ij,...kj->...ik", axes / widths[..., None, :], axes)


def pca_metric(offsets, floor: float) -> np.ndarray:
    """Offsets y - c (B, m) or per step (T, B, m) -> A (m, m) or (T, m, m): the paper's PCA ellipsoid.

    Rotate to the principal axes of the offsets, scale each axis by the
    largest |projection| (floored), then scale so that every offset lies in
    the unit ball. float64.
    """
    offsets = np.asarray(offsets, np.float64)
    _, axes = np.linalg.eigh(np.einsum("...bi,...bj->...ij", offsets, offsets))
    widths = np.max(np.abs(offsets @ axes), axis=-2)
    metric = _axes_metric(axes, widths, floor)
    spread = np.max(np.linalg.norm(offsets @ metric, axis=-1), axis=-1)
    return metric / np.where(spread > 0, spread, 1.0)[..., None, None]


def sensitivity_metric(jacobian, radius: float, floor: float) -> np.ndarray:
    """The centre's sensitivity dy_t/dx0 (..., m, n) -> A (..., m, m) of its image of the r0-ball.

    Through the SVD J = U S V^T (full U, stable at long horizons, where
    inverting J J^T loses definiteness): axes U, widths r0 * S (zero past
    rank n, then floored).
    """
    jacobian = np.asarray(jacobian, np.float64)
    m, n = jacobian.shape[-2:]
    u, s, _ = np.linalg.svd(jacobian, full_matrices=True)
    widths = np.zeros(jacobian.shape[:-2] + (m,))
    widths[..., : min(m, n)] = radius * s[..., : min(m, n)]
    return _axes_metric(u, widths, floor)


def cap_radius(slack, lam, dlam, limit: float) -> np.ndarray:
    """Stochastic Lipschitz cap radius, stable form, clipped to [0, limit].

    slack = mu * mbar - d >= 0, lam the local stretching, dlam its Lipschitz
    estimate; the root r of dlam r^2 + lam r = slack. float64.
    """
    slack = np.maximum(np.asarray(slack, np.float64), 0.0)
    lam, dlam = np.asarray(lam, np.float64), np.asarray(dlam, np.float64)
    denominator = lam + np.sqrt(lam * lam + 4.0 * dlam * slack)
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.where(denominator > 0, 2.0 * slack / np.where(denominator > 0, denominator, 1.0), limit)
    return np.clip(radius, 0.0, limit)


def cap_fraction(radius, sphere_radius: float, dim: int) -> np.ndarray:
    """Fraction of the sphere (radius R in R^dim) within Euclidean distance `radius` of a point on it."""
    import scipy.special  # only the Lipschitz bound needs it (~0.2 s to import)

    angle = 2.0 * np.arcsin(np.clip(np.asarray(radius, np.float64) / (2.0 * sphere_radius), 0.0, 1.0))
    small = 0.5 * scipy.special.betainc(0.5 * (dim - 1), 0.5, np.sin(angle) ** 2)
    return np.where(angle > 0.5 * np.pi, 1.0 - small, small)


def _distances(center: jax.Array, metric: jax.Array, ys: jax.Array) -> jax.Array:
    """|A_t (y_t - c_t)| per step: center (T, m), metric (T, m, m), ys (T, m) -> (T,)."""
    return jnp.linalg.norm(jnp.einsum("tij,tj->ti", metric, ys - center), axis=-1)


def _stretching(metric: jax.Array, jacobian: jax.Array) -> jax.Array:
    """sigma_max(A_t J_t) per step: metric (T, m, m), jacobian (T, m, n) -> (T,)."""
    aj = jnp.einsum("tij,tjk->tik", metric, jacobian)
    gram = jnp.einsum("tij,tik->tjk", aj, aj)
    return jnp.sqrt(jnp.maximum(jnp.linalg.eigvalsh(gram)[:, -1], 0.0))


@dataclasses.dataclass
class _Compiled:
    """The jitted pieces of one computation (with the system's XLA options) and a trace counter."""

    compiler_options: dict | None = None
    traces: int = 0

    def counted(self, fn: Callable) -> Callable:
        def traced(*args):
            self.traces += 1  # runs once per trace, not per call
            return fn(*args)

        return traced

    def jit(self, fn: Callable) -> Callable:
        return jax.jit(self.counted(fn), compiler_options=self.compiler_options)

    def programs(self, system: ClosedLoop, pieces: dict[str, tuple[Callable, tuple]], store: Path | None,
                 what: dict) -> dict[str, Callable]:
        """{name: compiled fn} for pieces {name: (fn, abstract args)}, compiled ahead on one thread each.

        XLA compiles without the GIL, so one piece compiles while the next is traced (the sampling program
        beside the rollout program's tracing). A system with a `program_id` keeps its compiled programs
        in `store` (`tubedagger.programs.export.kept_executable`, keyed by the id, `what`, the XLA options and
        this code), so a rerun neither traces, lowers nor compiles, and calls the very same executables.
        """
        from concurrent.futures import ThreadPoolExecutor

        from tubedagger.programs.export import kept_executable, program_key

        def build(name):
            fn, args = pieces[name]
            kept = system.program_id is not None and store is not None
            key = program_key(f"tube-{name}", {"system": system.program_id, **what,
                                               "options": self.compiler_options}) if kept else name
            return kept_executable(self.counted(fn), args, store if kept else None, key,
                                   compiler_options=self.compiler_options)

        with ThreadPoolExecutor(max_workers=len(pieces)) as pool:
            futures = {name: pool.submit(build, name) for name in pieces}
            return {name: future.result() for name, future in futures.items()}


def _chunk(config: GoTubeConfig) -> int:
    """The largest divisor of batch_size <= jacobian_chunk: lax.map then traces one chunk, no remainder."""
    chunk = min(config.jacobian_chunk, config.batch_size)
    while config.batch_size % chunk:
        chunk -= 1
    return chunk


def _make_sample(system: ClosedLoop, config: GoTubeConfig, kind: str) -> Callable:
    """(key, index, probe) -> starts: batch `index` of i.i.d. starts, drawn with fold_in(key, index).

    Sphere and ball: initial states x0 (B, n), `probe` puts c0 itself in row 0.
    Reset: B reset keys (B, 2) (the rollout program starts row 0 of the probe from c0).

    Compiled on its own: inside the rollout program the random bits cost XLA
    more compile time (~0.9 s on Van der Pol) than this separate program (~0.3 s).
    """
    c0 = jnp.asarray(system.center0)

    def sample(key, index, probe):
        key = jax.random.fold_in(key, index)
        if kind == "reset":
            return jax.random.split(key, config.batch_size)
        x0 = initial_states(system, kind, config.radius, key, config.batch_size)
        return x0.at[0].set(jnp.where(probe, c0, x0[0]))

    return sample


def _make_evaluate(system: ClosedLoop, config: GoTubeConfig, kind: str) -> Callable:
    """(center, metric, starts, probe) -> distances (B, T), stretching (B, T) or None, outputs (B, T, m),
    and the batch's largest pair quotient |lam_2k - lam_2k+1| / |x_2k - x_2k+1| (T,) or None."""
    expected = (system.horizon, system.output_dim)

    def checked(ys):  # runs once, while tracing
        if ys.shape[-2:] != expected:
            raise ValueError(f"system {system.name!r}: trajectory gives shape {ys.shape[-2:]}, expected "
                             f"(horizon, output_dim) = {expected}")
        return ys

    def evaluate(center, metric, x0, probe):
        if config.bound == "order":
            if kind == "reset":
                nominal = (jnp.arange(config.batch_size) == 0) & probe
                ys = checked(system.map_starts(system.reset_trajectory, (x0, nominal)))
            else:
                ys = checked(system.map_starts(system.trajectory, x0))
            return jax.vmap(_distances, in_axes=(None, None, 0))(center, metric, ys), None, ys, None

        def one(x):
            ys, jac = system.trajectory_and_jacobian(x)
            return _distances(center, metric, checked(ys)), _stretching(metric, jac), ys

        chunk = _chunk(config)
        if system.sequential or chunk == config.batch_size:
            # One start at a time, or a plain vmap for one chunk (lax.map with batch_size would wrap the
            # vmap in a scan that costs compile time).
            dist, lam, ys = system.map_starts(one, x0)
        else:
            dist, lam, ys = jax.lax.map(one, x0, batch_size=chunk)
        gap = jnp.linalg.norm(x0[0::2] - x0[1::2], axis=-1)
        quotient = jnp.abs(lam[0::2] - lam[1::2]) / jnp.where(gap > 0, gap, jnp.inf)[:, None]
        return dist, lam, ys, jnp.max(quotient, axis=0)

    return evaluate


def probe_shape(system: ClosedLoop | None, config: GoTubeConfig, probe_ys: np.ndarray,
                jacobian_at_c0: Callable[[], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Probe outputs (B, T, m), row 0 from c0 -> (center (T, m), metric (T, m, m)), float32, on the host."""
    probe_ys = np.asarray(probe_ys, np.float64)
    center = probe_ys[0] if config.center == "nominal" else probe_ys[1:].mean(axis=0)
    horizon, m = center.shape
    if config.metric == "ball":
        metric = np.broadcast_to(np.eye(m), (horizon, m, m))
    elif config.metric == "pca":
        metric = pca_metric(np.swapaxes(probe_ys[1:] - center[None], 0, 1), config.metric_floor)
    else:
        metric = sensitivity_metric(jacobian_at_c0(), config.radius, config.metric_floor)
    # Symmetrise after rounding to float32, so the stored metric is exactly symmetric.
    metric = metric.astype(np.float32)
    return center.astype(np.float32), 0.5 * (metric + np.swapaxes(metric, 1, 2))


def probe_scale(center: np.ndarray, metric: np.ndarray, probe_ys: np.ndarray) -> np.ndarray:
    """(T,) s_t: the probe batch's largest |A_t (y_t - c_t)| per step, for probe_ys (B, T, m).

    A step where the probe does not spread (every output at the centre) keeps a
    tiny scale rather than 0, so the joint scores d_t / s_t stay finite.
    """
    scale = host_distances(center, metric, probe_ys).max(axis=0)
    return np.maximum(scale, max(1e-6 * float(scale.max()), 1e-12))


def calibrated_scale(distances: np.ndarray, gamma: float) -> np.ndarray:
    """(T,) s_t: the (1 - gamma)-quantile per step of a calibration batch's distances (B, T).

    Robust where the largest of a batch is not (one far sample sets a maximum), and at the level of the
    claim, so the joint radius mu * S_(k) * s_t is the per-step radius times one inflation factor. Floored
    like `probe_scale` where the batch does not spread.
    """
    scale = np.quantile(np.asarray(distances, np.float64), 1.0 - gamma, axis=0)
    return np.maximum(scale, max(1e-6 * float(scale.max()), 1e-12))


def tube_radius(largest: np.ndarray, mu: float) -> np.ndarray:
    """(T,) float32 radii r_t = mu * the counted quantile (T,) (see `tube.order`), kept > 0 (a slice needs a
    radius)."""
    return np.maximum(mu * np.maximum(largest, 0.0), 1e-12).astype(np.float32)


def order_radius(counted: np.ndarray, scale: np.ndarray, *, rule: str, gamma: float, delta: float, mu: float,
                 joint: bool) -> tuple[np.ndarray, np.ndarray, int, float, float | None]:
    """The radii the claim needs from counted distances (N, T) and the per-step scale (T,).

    Returns (radius (T,), per_step_radius (T,), k, miss, S_(k) or None): the joint statement's radius
    mu * S_(k) * scale_t, S_(k) the k-th smallest normalised score max_t d_t / scale_t (`joint`), else the
    per-step radius mu * the k-th smallest d_t per slice; k and its miss probability from `order.rank_for`.
    """
    rank, miss = order.rank_for(rule, counted.shape[0], gamma, delta)
    per_step = order.kth_smallest(counted, rank)  # (T,) the per-step statement's quantile
    joint_quantile = float(order.kth_smallest((counted / scale).max(axis=1), rank)) if joint else None
    largest = joint_quantile * scale if joint else per_step
    return tube_radius(largest, mu), tube_radius(per_step, mu), rank, miss, joint_quantile


def host_distances(center: np.ndarray, metric: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """|A_t (y_t - c_t)| for ys (B, T, m) -> (B, T), float64 on the host."""
    offsets = np.swapaxes(np.asarray(ys, np.float64) - center, 0, 1)  # (T, B, m)
    return np.linalg.norm(offsets @ np.swapaxes(metric.astype(np.float64), 1, 2), axis=-1).T


def _log_uncovered(dist: np.ndarray, lam: np.ndarray, mbar: np.ndarray, dlam: np.ndarray, *,
                   config: GoTubeConfig, dim: int) -> np.ndarray:
    """Sum over samples of log(1 - cap): dist, lam (N, T) -> (T,) per step, or (1,) for the joint statement."""
    radius = cap_radius(config.mu_used * mbar - dist, lam, dlam, 2.0 * config.radius)
    if config.statement == "joint":
        radius = radius.min(axis=1, keepdims=True)  # the cap where every step holds
    with np.errstate(divide="ignore"):  # a cap of the whole sphere: log(0) = -inf, the sphere is covered
        return np.sum(np.log1p(-np.minimum(cap_fraction(radius, config.radius, dim), 1.0)), axis=0)


def compute_tube(system: ClosedLoop, config: GoTubeConfig | None = None, *, key: jax.Array,
                 progress_fn: Callable[[int, dict], None] | None = None,
                 store: Path | None = None) -> tuple[Tube, TubeReport]:
    """Build the tube of `system` under `config`; return (tube, report).

    `progress_fn(samples, {"coverage": min over steps, "worst_step": t,
    "batches": k, "measure": what "coverage" is, `measure_words`})` is called on the host after every batch
    ("coverage" is the confidence of the claim for the order-statistic bound). Emits a
    CoverageWarning (and returns the tube, report.converged False) when
    max_samples runs out first. Raises ValueError when the initial set or
    the bound does not fit the system (see `GoTubeConfig.initial_set_for`).
    `store` (e.g. `programs.cache.program_store()`, a folder per machine) keeps the compiled programs of
    a system with a `program_id` on disk (`tubedagger.programs.export.kept_executable`); None: nothing is kept.

    The centre, metric and scale come from a probe batch (index 0, c0 in
    row 0; reset starts: the nominal trajectory); the radius and the bound
    from fresh batches k = 1, 2, ... drawn with fold_in(key, k), so the samples the bounds
    count are independent of what they are measured in (a metric fitted to
    the very samples that set the radius would break the order argument).
    """
    config = config or GoTubeConfig()
    kind = config.initial_set_for(system)
    start = time.perf_counter()
    compiled = _Compiled(compiler_options=system.compiler_options)
    batch, horizon, m = config.batch_size, system.horizon, system.output_dim
    key = jnp.asarray(key)
    sample_fn = _make_sample(system, config, kind)
    flag, index = jax.ShapeDtypeStruct((), jnp.bool_), jax.ShapeDtypeStruct((), jnp.int32)
    key_spec = jax.ShapeDtypeStruct(key.shape, key.dtype)
    starts_spec = jax.eval_shape(sample_fn, key_spec, index, flag)
    shape_spec = (jax.ShapeDtypeStruct((horizon, m), jnp.float32), jax.ShapeDtypeStruct((horizon, m, m), jnp.float32))
    programs = compiled.programs(system, {
        "sample": (sample_fn, (key_spec, index, flag)),
        "evaluate": (_make_evaluate(system, config, kind), (*shape_spec, starts_spec, flag)),
    }, store, {"kind": kind, "radius": config.radius, "batch_size": batch, "bound": config.bound,
               "chunk": _chunk(config), "sequential": system.sequential, "key": [key.shape, str(key.dtype)]})

    def sample(batch_index, probe):
        return programs["sample"](key if batch_index >= 0 else jax.random.fold_in(key, CALIBRATION_STREAM),
                                  np.int32(max(batch_index, 0)), np.bool_(probe))

    def evaluate(center, metric, starts, probe):
        return programs["evaluate"](center, metric, starts, np.bool_(probe))

    def jacobian_at_c0():
        return np.asarray(compiled.jit(lambda x: system.trajectory_and_jacobian(x)[1])(jnp.asarray(system.center0)))

    # The probe runs through the same compiled `evaluate` (any centre and metric
    # will do for its outputs): no second compilation of the closed loop.
    placeholder = (np.zeros((horizon, m), np.float32), np.broadcast_to(np.eye(m, dtype=np.float32), (horizon, m, m)))
    probe_ys = np.asarray(evaluate(*placeholder, sample(0, True), True)[2])
    _check_finite(system, config, probe_ys.max(axis=(0, 2)), "the probe batch")
    center, metric = probe_shape(system, config, probe_ys, jacobian_at_c0)

    joint = config.statement == "joint" and config.bound == "order"
    if joint and config.joint_scale == "calibrated":
        # A batch of its own (its keys are no counted batch's): the joint scores stay i.i.d. given s_t.
        calibration = np.asarray(evaluate(center, metric, sample(CALIBRATION, False), False)[0], np.float64)
        _check_finite(system, config, calibration.max(axis=0), "the calibration batch")
        scale = calibrated_scale(calibration, config.gamma)
    else:
        scale = probe_scale(center, metric, probe_ys)

    dists, lams = [], []
    mbar, dlam = np.full(horizon, -np.inf), np.zeros(horizon)
    farthest, best = np.zeros((horizon, m), np.float32), np.full(horizon, -np.inf)
    cover = np.zeros(horizon)
    rule = config.quantile_rule
    while len(dists) * batch < config.capacity:
        dist, lam, ys, quotient = evaluate(center, metric, sample(len(dists) + 1, False), False)
        dist = np.asarray(dist, np.float64)
        _check_finite(system, config, dist.max(axis=0), f"batch {len(dists) + 1}")
        dists.append(dist)
        mbar = np.maximum(mbar, dist.max(axis=0))
        samples = len(dists) * batch
        if config.bound == "order":
            cover = np.full(horizon, 1.0 - order.rank_for(rule, samples, config.gamma, config.delta)[1])
        else:
            lams.append(np.asarray(lam, np.float64))
            dlam = np.maximum(dlam, np.asarray(quotient, np.float64))
            logs = _log_uncovered(np.concatenate(dists), np.concatenate(lams), mbar, dlam, config=config,
                                  dim=system.state_dim)
            cover = np.broadcast_to(math.sqrt(1.0 - config.gamma) * -np.expm1(logs), (horizon,)).copy()
        better = dist.max(axis=0) > best
        if better.any():
            rows = np.argmax(dist, axis=0)[better]
            farthest[better] = np.asarray(ys)[rows, np.flatnonzero(better)]
            best = np.where(better, dist.max(axis=0), best)
        if progress_fn is not None:
            progress_fn(samples, {"coverage": float(cover.min()), "worst_step": int(cover.argmin()),
                                  "batches": len(dists), "measure": measure_words(config.bound, config.gamma)})
        if cover.min() >= config.target:
            break

    counted = np.concatenate(dists)  # (N, T)
    samples = counted.shape[0]
    radius, per_step_radius, rank, miss, joint_quantile = order_radius(
        counted, scale, rule=rule, gamma=config.gamma, delta=config.delta, mu=config.mu_used, joint=joint)
    inflation = np.asarray(radius, np.float64) / np.asarray(per_step_radius, np.float64)
    converged = bool(cover.min() >= config.target)
    if not converged:
        warnings.warn(
            f"max_samples = {config.max_samples} reached with {measure_words(config.bound, config.gamma)} "
            f"{cover.min():.4f} at step {int(cover.argmin())} (needed {config.target:.4f}); "
            + (f"the claim P >= {1 - config.gamma:.4g} holds at that confidence only" if config.bound == "order"
               else f"the tube holds each fresh trajectory with the probability reached, not 1 - gamma = "
                    f"{1 - config.gamma:.4f}"), CoverageWarning, stacklevel=2)
    tube = Tube(t=jnp.asarray(system.times()), center=jnp.asarray(center), metric=jnp.asarray(metric),
                radius=jnp.asarray(radius), coordinates=system.coordinates)
    report = TubeReport(
        samples=samples, batches=len(dists), coverage=cover, converged=converged, target=config.target,
        statement=config.statement, initial_set=kind, bound=config.bound,
        order_confidence=1.0 - miss, order_miss=miss, order_rank=rank, quantile=rule, delta=config.delta,
        joint_quantile=joint_quantile, scale=scale.astype(np.float32),
        joint_scale=config.joint_scale if joint else None, per_step_radius=per_step_radius,
        joint_inflation=(float(np.median(inflation)), float(np.max(inflation))),
        rollouts=(len(dists) + 1 + int(joint and config.joint_scale == "calibrated")) * batch,
        farthest=farthest, compilations=compiled.traces, seconds=time.perf_counter() - start, gamma=config.gamma)
    return tube, report


def _check_finite(system: ClosedLoop, config: GoTubeConfig, per_step: np.ndarray, what: str) -> None:
    finite = np.isfinite(per_step)
    if not finite.all():
        raise ValueError(f"system {system.name!r}: rollouts of {what} are not finite from step "
                         f"{int(np.argmin(finite))} on (the dynamics diverged from the initial set, radius "
                         f"{config.radius}); a tube needs finite trajectories: try a smaller radius")


def tube_metadata(system: ClosedLoop, config: GoTubeConfig, report: TubeReport, *, seed: int) -> dict:
    """The JSON metadata stored with a computed tube (see `tube.io` for the keys every reader relies on)."""
    from tubedagger import __version__

    return {
        **system.metadata,
        "system": system.metadata.get("system", system.name),
        "env": system.env,
        "coordinates": system.coordinates,
        "state_dim": system.state_dim,
        "center0": [float(v) for v in system.center0],
        "dt": float(system.dt),
        "statement": report.statement, "initial_set": report.initial_set, "bound": config.bound,
        "bound_status": "distribution-free (order statistics)" if config.bound == "order"
        else "heuristic (GoTube's Lipschitz caps; dlam has no stated confidence)",
        "gamma": config.gamma, "probability": 1.0 - config.gamma, "mu": config.mu_used,
        "r0": config.radius if report.initial_set != "reset" else None,
        "delta": config.delta if config.bound == "order" else None,
        "order_confidence": report.order_confidence, "order_miss": report.order_miss,
        "order_rank": report.order_rank, "quantile": report.quantile,
        "joint_quantile": report.joint_quantile, "joint_scale": report.joint_scale,
        "joint_inflation_median": report.joint_inflation[0], "joint_inflation_max": report.joint_inflation[1],
        "rollouts": report.rollouts, "expert_calls": report.rollouts * int(system.horizon),
        "claim": report.claim(),
        "batch_size": config.batch_size, "max_samples": config.max_samples,
        "metric_type": config.metric, "center_type": config.center,
        "samples": report.samples, "min_coverage": report.min_coverage, "target": report.target,
        "converged": report.converged,
        "seconds": round(report.seconds, 3), "seed": int(seed), "package_version": __version__,
    }
