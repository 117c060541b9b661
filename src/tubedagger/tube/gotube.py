"""GoTube-style stochastic reach-tube construction (Gruenbacher et al. 2022).

Given a `ClosedLoop` x0 (n,) -> y (T, m), the ball B(c0, r0) of initial
states, and (gamma, mu):

1. Sample the sphere |x0 - c0| = r0 uniformly (normalised Gaussian vectors).
2. Roll out fixed-size batches (vmapped). Per step t the centre c_t is the
   nominal trajectory from c0 (or a probe batch's mean), the metric A_t is
   fixed from a probe batch (see `metrics`), and the radius is
   r_t = mu * mbar_t, mbar_t = the largest |A_t (y_t - c_t)| over the samples
   of the counted batches, which are fresh (independent of A_t).
3. Add batches until the coverage bound reaches 1 - gamma at every step, or
   until `max_samples` (then a warning states the coverage reached).

Bounds (`GoTubeConfig.bound`), both per time step:

* "lipschitz" (GoTube's): around each sample x a stochastic Lipschitz cap of
  radius r_x on the sphere, inside which |A_t(y_t - c_t)| <= mu * mbar_t:
  r_x = 2 (mu mbar - d) / (lam + sqrt(lam^2 + 4 dlam (mu mbar - d))), the
  numerically stable form of the root of dlam r^2 + lam r = mu mbar - d
  (the textbook form cancels to 0/0 for linear systems, dlam = 0, and never
  terminates; this one gives r = (mu mbar - d) / lam there). lam is the
  local stretching sigma_max(A_t dy_t/dx0), exact from forward-mode
  Jacobians through the closed loop; dlam the largest difference quotient
  |lam_i - lam_j| / |x_i - x_j| over disjoint random sample pairs (GoTube
  fits an extreme-value quantile to the same quotients). A cap covers the
  fraction I_{sin^2 theta}((n-1)/2, 1/2) / 2 of the sphere (theta its
  angular radius, the regularised incomplete beta function), and the
  coverage bound is sqrt(1 - gamma) * (1 - prod_x (1 - cap_x)) as in GoTube.
* "order": distribution-free. mbar_t is the largest of N i.i.d. samples, so
  P(a fresh sample's distance exceeds mbar_t) > gamma has probability at
  most (1 - gamma)^N; the bound reached is 1 - (1 - gamma)^N, the confidence
  that slice t holds a fresh trajectory's y_t with probability >= 1 - gamma.
  It needs no derivatives (for systems that are not differentiable).

Both statements hold for each step on its own. For the whole tube (every
step at once) only the union bound follows, 1 - T * gamma, which is vacuous
for long horizons; tests and `bench/bench_tube.py` measure the fraction of
fresh trajectories that stay inside at every step instead.

All jitted functions have fixed shapes (batch, horizon), so they compile once per tube, whatever the horizon or the number of batches
(`TubeReport.compilations` counts the traces).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import betainc

from tubedagger.tube.systems import ClosedLoop
from tubedagger.tube.tube import Tube

METRICS = ("pca", "ball", "sensitivity")
CENTERS = ("nominal", "mean")
BOUNDS = ("lipschitz", "order")


class CoverageWarning(UserWarning):
    """The sample budget ran out before the coverage bound reached 1 - gamma."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class GoTubeConfig:
    """Settings of a tube computation (defaults: the paper's gamma 0.2, mu 1.1, r0 0.1, batch 512)."""

    gamma: float = 0.2
    """Allowed probability of a fresh sample outside a slice, in (0, 1)."""
    mu: float = 1.1
    """Tightness factor > 1: r_t = mu * largest sample distance."""
    radius: float = 0.1
    """r0, the radius of the ball of initial states."""
    batch_size: int = 512
    """Samples per batch (the fixed vmapped shape)."""
    max_samples: int = 16384
    """Give up (with a CoverageWarning) after this many samples."""
    metric: str = "pca"
    """"pca" (principal axes of the probe batch, scaled to hold it), "ball"
    (identity), or "sensitivity" (the centre's linearised image of the ball)."""
    center: str = "nominal"
    """"nominal" (the trajectory from c0) or "mean" (the probe batch's mean)."""
    bound: str = "lipschitz"
    """"lipschitz" (GoTube's caps, needs derivatives) or "order" (distribution-free)."""
    delta: float = 1e-3
    """For bound "order": stop once (1 - gamma)^N <= delta."""
    metric_floor: float = 2e-3
    """Smallest axis of a PCA or sensitivity ellipsoid, relative to its largest.
    Degenerate directions (constant observation dims, more outputs than
    initial dims) get this width instead of zero, so metrics stay positive
    definite with condition number <= 1 / metric_floor^2 = 2.5e5."""
    jacobian_chunk: int = 64
    """Samples per vmapped Jacobian evaluation (bounds the memory of
    chunk * T * m * n floats)."""

    def __post_init__(self):
        checks = [
            ("gamma", 0.0 < self.gamma < 1.0, "in (0, 1)"),
            ("mu", self.mu > 1.0, "> 1"),
            ("radius", self.radius > 0.0, "> 0"),
            ("batch_size", self.batch_size >= 2 and self.batch_size % 2 == 0, "an even integer >= 2"),
            ("max_samples", self.max_samples >= self.batch_size, f">= batch_size ({self.batch_size})"),
            ("metric", self.metric in METRICS, f"one of {METRICS}"),
            ("center", self.center in CENTERS, f"one of {CENTERS}"),
            ("bound", self.bound in BOUNDS, f"one of {BOUNDS}"),
            ("delta", 0.0 < self.delta < 1.0, "in (0, 1)"),
            ("metric_floor", 0.0 < self.metric_floor <= 1.0, "in (0, 1]"),
            ("jacobian_chunk", self.jacobian_chunk >= 1, ">= 1"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r}; it must be {allowed}")

    @property
    def capacity(self) -> int:
        """max_samples rounded up to whole batches: the most samples a computation uses."""
        return -(-self.max_samples // self.batch_size) * self.batch_size


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeReport:
    """What a tube computation did; `metadata()` is stored in the tube file."""

    samples: int
    """Samples the bounds count (whole batches); the probe batch that fixed the metric comes on top."""
    batches: int
    coverage: np.ndarray
    """(T,) the bound reached per step (see the module docstring)."""
    converged: bool
    """True when coverage >= 1 - gamma at every step."""
    farthest: np.ndarray
    """(T, m) the sample output farthest from the centre (in the metric) per step."""
    compilations: int
    """Traces of the jitted functions (constant in horizon and batches)."""
    seconds: float

    @property
    def min_coverage(self) -> float:
        return float(np.min(self.coverage))


def sample_sphere(key: jax.Array, num: int, dim: int) -> jax.Array:
    """(num, dim) points uniform on the unit sphere in R^dim (normalised Gaussians)."""
    g = jax.random.normal(key, (num, dim))
    return g / jnp.linalg.norm(g, axis=-1, keepdims=True)


def _axes_metric(axes: jax.Array, widths: jax.Array, floor: float) -> jax.Array:
    """A = V diag(1 / w) V^T for orthonormal columns V (m, m) and widths (m,), floored."""
    largest = jnp.max(widths)
    widths = jnp.maximum(widths, jnp.maximum(floor * largest, 1e-12))
    return (axes / widths) @ axes.T


def pca_metric(offsets: jax.Array, floor: float) -> jax.Array:
    """Offsets y - c (B, m) -> A (m, m): the paper's PCA ellipsoid.

    Rotate to the principal axes of the offsets, scale each axis by the
    largest |projection| (floored), then scale so that every offset lies in
    the unit ball.
    """
    _, axes = jnp.linalg.eigh(offsets.T @ offsets)
    widths = jnp.max(jnp.abs(offsets @ axes), axis=0)
    metric = _axes_metric(axes, widths, floor)
    spread = jnp.max(jnp.linalg.norm(offsets @ metric, axis=-1))
    return metric / jnp.where(spread > 0, spread, 1.0)


def sensitivity_metric(jacobian: jax.Array, radius: float, floor: float) -> jax.Array:
    """The centre's sensitivity dy_t/dx0 (m, n) -> A (m, m) of its image of the r0-ball.

    Through the SVD J = U S V^T (full U, stable at long horizons, where
    inverting J J^T loses definiteness): axes U, widths r0 * S (zero past
    rank n, then floored).
    """
    m, n = jacobian.shape
    u, s, _ = jnp.linalg.svd(jacobian, full_matrices=True)
    widths = jnp.zeros(m).at[: min(m, n)].set(radius * s[: min(m, n)])
    return _axes_metric(u, widths, floor)


def cap_radius(slack: jax.Array, lam: jax.Array, dlam: jax.Array, limit: float) -> jax.Array:
    """Stochastic Lipschitz cap radius, stable form, clipped to [0, limit].

    slack = mu * mbar - d >= 0, lam the local stretching, dlam its Lipschitz
    bound; the root r of dlam r^2 + lam r = slack.
    """
    slack = jnp.maximum(slack, 0.0)
    denominator = lam + jnp.sqrt(lam * lam + 4.0 * dlam * slack)
    radius = jnp.where(denominator > 0, 2.0 * slack / jnp.where(denominator > 0, denominator, 1.0), limit)
    return jnp.clip(radius, 0.0, limit)


def cap_fraction(radius: jax.Array, sphere_radius: float, dim: int) -> jax.Array:
    """Fraction of the sphere (radius R in R^dim) within Euclidean distance `radius` of a point on it."""
    angle = 2.0 * jnp.arcsin(jnp.clip(radius / (2.0 * sphere_radius), 0.0, 1.0))
    small = 0.5 * betainc(0.5 * (dim - 1), 0.5, jnp.sin(angle) ** 2)
    return jnp.where(angle > 0.5 * jnp.pi, 1.0 - small, small)


def _stretching(metric: jax.Array, jacobian: jax.Array) -> jax.Array:
    """sigma_max(A_t J_t) per step: metric (T, m, m), jacobian (T, m, n) -> (T,)."""
    aj = jnp.einsum("tij,tjk->tik", metric, jacobian)
    gram = jnp.einsum("tij,tik->tjk", aj, aj)
    return jnp.sqrt(jnp.maximum(jnp.linalg.eigvalsh(gram)[:, -1], 0.0))


@dataclasses.dataclass
class _Compiled:
    """The jitted pieces of one computation and a trace counter."""

    traces: int = 0

    def counted(self, fn: Callable) -> Callable:
        def traced(*args):
            self.traces += 1  # runs once per trace, not per call
            return fn(*args)

        return jax.jit(traced)


def _distances(center: jax.Array, metric: jax.Array, ys: jax.Array) -> jax.Array:
    """|A_t (y_t - c_t)| per step: center (T, m), metric (T, m, m), ys (T, m) -> (T,)."""
    return jnp.linalg.norm(jnp.einsum("tij,tj->ti", metric, ys - center), axis=-1)


def _make_shape(system: ClosedLoop, config: GoTubeConfig) -> Callable:
    """Probe outputs ys (B, T, m), row 0 from c0 -> (center (T, m), metric (T, m, m))."""

    def shape(ys):
        center = ys[0] if config.center == "nominal" else jnp.mean(ys[1:], axis=0)
        horizon, m = center.shape
        if config.metric == "ball":
            metric = jnp.broadcast_to(jnp.eye(m, dtype=jnp.float32), (horizon, m, m))
        elif config.metric == "pca":
            metric = jax.vmap(pca_metric, in_axes=(1, None))(ys[1:] - center[None], config.metric_floor)
        else:
            jacobian = jax.jacfwd(system.trajectory)(jnp.asarray(system.center0))  # (T, m, n) at c0
            metric = jax.vmap(sensitivity_metric, in_axes=(0, None, None))(jacobian, config.radius,
                                                                             config.metric_floor)
        return center, metric

    return shape


def _make_evaluate(system: ClosedLoop, config: GoTubeConfig) -> Callable:
    """(center, metric, key, index, probe) -> distances (B, T), stretching (B, T), outputs (B, T, m),
    the batch's largest distance (T,) and largest pair quotient |lam_2k - lam_2k+1| / |x_2k - x_2k+1| (T,).

    Batch `index` starts from B uniform samples on the sphere |x0 - c0| = r0
    drawn with fold_in(key, index); `probe` puts c0 itself in row 0. The
    sampling is inside the compiled function: as eager operations it would
    compile a handful of small programs of its own.
    """
    chunk = min(config.jacobian_chunk, config.batch_size)
    c0, r0 = jnp.asarray(system.center0), float(config.radius)
    expected = (system.horizon, system.output_dim)

    def checked(ys):  # runs once, while tracing
        if ys.shape[-2:] != expected:
            raise ValueError(f"system {system.name!r}: trajectory gives shape {ys.shape[-2:]}, expected "
                             f"(horizon, output_dim) = {expected}")
        return ys

    def evaluate(center, metric, key, index, probe):
        x0 = c0 + r0 * sample_sphere(jax.random.fold_in(key, index), config.batch_size, system.state_dim)
        x0 = x0.at[0].set(jnp.where(probe, c0, x0[0]))
        if config.bound == "order":
            ys = checked(jax.vmap(system.trajectory)(x0))
            dist = jax.vmap(_distances, in_axes=(None, None, 0))(center, metric, ys)
            lam = jnp.zeros_like(dist)
        else:
            def one(x):
                # has_aux returns the trajectory itself along with its Jacobian (T, m, n).
                jac, ys = jax.jacfwd(lambda z: (checked(system.trajectory(z)),) * 2, has_aux=True)(x)
                return _distances(center, metric, ys), _stretching(metric, jac), ys

            dist, lam, ys = jax.lax.map(one, x0, batch_size=chunk)
        gap = jnp.linalg.norm(x0[0::2] - x0[1::2], axis=-1)
        quotient = jnp.abs(lam[0::2] - lam[1::2]) / jnp.where(gap > 0, gap, jnp.inf)[:, None]
        return dist, lam, ys, jnp.max(dist, axis=0), jnp.max(quotient, axis=0)

    return evaluate


def _make_log_uncovered(system: ClosedLoop, config: GoTubeConfig) -> Callable:
    """(dist (B, T), lam (B, T), mbar (T,), dlam (T,)) -> sum over the batch of log(1 - cap) (T,)."""
    r0, n = float(config.radius), system.state_dim

    def log_uncovered(dist, lam, mbar, dlam):
        radius = cap_radius(config.mu * mbar - dist, lam, dlam, 2.0 * r0)
        return jnp.sum(jnp.log1p(-jnp.minimum(cap_fraction(radius, r0, n), 1.0)), axis=0)

    return log_uncovered


def compute_tube(system: ClosedLoop, config: GoTubeConfig | None = None, *, key: jax.Array,
                 progress_fn: Callable[[int, dict], None] | None = None) -> tuple[Tube, TubeReport]:
    """Build the tube of `system` under `config`; return (tube, report).

    `progress_fn(samples, {"coverage": min over steps, "worst_step": t,
    "batches": k})` is called on the host after every batch. Emits a
    CoverageWarning (and returns the tube, report.converged False) when
    max_samples runs out first.

    The centre and metric come from a probe batch (index 0, c0 in row 0);
    the radius and the coverage bound from fresh batches k = 1, 2, ...
    (`c0 + r0 * sample_sphere(fold_in(key, k), B, n)`), so the samples the
    bounds count are independent of the metric they are measured in (a
    metric fitted to the very samples that set the radius would make the
    order-statistics argument fail).

    GoTube recomputes every cap after each batch (the largest distance and
    the stretching bound move). Here each batch's caps are summed by one
    fixed-shape function, so a round costs one pass over the batches so far
    and memory grows with the samples used, not with max_samples.
    """
    config = config or GoTubeConfig()
    start = time.perf_counter()
    compiled = _Compiled()
    shape = compiled.counted(_make_shape(system, config))
    evaluate = compiled.counted(_make_evaluate(system, config))
    log_uncovered = compiled.counted(_make_log_uncovered(system, config))
    batch, horizon, m = config.batch_size, system.horizon, system.output_dim
    # The probe runs through the same compiled `evaluate` (any centre and metric
    # will do for its outputs): no second compilation of the closed loop.
    placeholder = (np.zeros((horizon, m), np.float32), np.broadcast_to(np.eye(m, dtype=np.float32), (horizon, m, m)))
    center, metric = shape(evaluate(*placeholder, key, 0, True)[2])

    stored = []  # per batch: (dist (B, T), lam (B, T))
    mbar, dlam = np.full(horizon, -np.inf, np.float32), np.zeros(horizon, np.float32)  # host side: no eager ops
    farthest, best = np.zeros((horizon, m), np.float32), np.full(horizon, -np.inf)
    target = 1.0 - config.gamma if config.bound == "lipschitz" else 1.0 - config.delta
    cover = np.zeros(horizon)
    while len(stored) * batch < config.capacity:
        dist, lam, ys, batch_max, batch_quotient = evaluate(center, metric, key, len(stored) + 1, False)
        finite = np.isfinite(np.asarray(batch_max))
        if not finite.all():
            raise ValueError(f"system {system.name!r}: rollouts of batch {len(stored) + 1} are not finite from step "
                             f"{int(np.argmin(finite))} on (the dynamics diverged from the ball of radius "
                             f"{config.radius}); a tube needs finite trajectories: try a smaller radius")
        stored.append((dist, lam))
        mbar, dlam = np.maximum(mbar, np.asarray(batch_max)), np.maximum(dlam, np.asarray(batch_quotient))
        samples = len(stored) * batch
        if config.bound == "order":
            cover = np.full(horizon, 1.0 - (1.0 - config.gamma) ** samples)
        else:
            total = np.sum([np.asarray(log_uncovered(d, lm, mbar, dlam), np.float64) for d, lm in stored], axis=0)
            cover = math.sqrt(1.0 - config.gamma) * (1.0 - np.exp(total))
        better = np.asarray(batch_max) > best
        if better.any():
            rows = np.argmax(np.asarray(dist), axis=0)[better]
            farthest[better] = np.asarray(ys[rows, np.flatnonzero(better)])
            best = np.where(better, np.asarray(batch_max), best)
        if progress_fn is not None:
            progress_fn(samples, {"coverage": float(cover.min()), "worst_step": int(cover.argmin()),
                                  "batches": len(stored)})
        if cover.min() >= target:
            break

    radius = np.maximum(config.mu * np.maximum(np.asarray(mbar), 0.0), 1e-12).astype(np.float32)
    converged = bool(cover.min() >= target)
    if not converged:
        warnings.warn(
            f"max_samples = {config.max_samples} reached with coverage {cover.min():.4f} at step "
            f"{int(cover.argmin())} (target {target:.4f}); the tube holds each fresh trajectory with "
            f"the probability reached, not 1 - gamma = {1 - config.gamma:.4f}", CoverageWarning, stacklevel=2)
    tube = Tube(t=jnp.asarray(system.times()), center=jnp.asarray(center, jnp.float32),
                metric=jnp.asarray(metric, jnp.float32), radius=jnp.asarray(radius))
    report = TubeReport(samples=len(stored) * batch, batches=len(stored), coverage=cover, converged=converged,
                        farthest=farthest, compilations=compiled.traces, seconds=time.perf_counter() - start)
    return tube, report


def tube_metadata(system: ClosedLoop, config: GoTubeConfig, report: TubeReport, *, seed: int) -> dict:
    """The JSON metadata stored with a computed tube."""
    from tubedagger import __version__

    return {
        **system.metadata,
        "system": system.metadata.get("system", system.name),
        "env": system.env,
        "coordinates": system.coordinates,
        "state_dim": system.state_dim,
        "center0": [float(v) for v in system.center0],
        "dt": float(system.dt),
        "gamma": config.gamma, "mu": config.mu, "r0": config.radius,
        "batch_size": config.batch_size, "max_samples": config.max_samples,
        "metric_type": config.metric, "center_type": config.center, "bound": config.bound,
        "delta": config.delta if config.bound == "order" else None,
        "samples": report.samples, "min_coverage": report.min_coverage, "converged": report.converged,
        "seconds": round(report.seconds, 3), "seed": int(seed), "package_version": __version__,
    }
