"""GoTube-style stochastic reach-tube construction (Gruenbacher et al. 2022).

Given a `ClosedLoop` x0 (n,) -> y (T, m), the ball B(c0, r0) of initial
states, and (gamma, mu):

1. Sample the sphere |x0 - c0| = r0 uniformly (normalised Gaussian vectors).
2. Roll out fixed-size batches (vmapped). Per step t the centre c_t is the
   nominal trajectory from c0 (or the first batch's mean), the metric A_t is
   fixed from the first batch (see `metrics`), and the radius is
   r_t = mu * mbar_t, mbar_t = the largest |A_t (y_t - c_t)| over all samples.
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

All jitted functions have fixed shapes (batch, horizon, max_samples), so they
compile once per tube, whatever the horizon or the number of batches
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
    """"pca" (principal axes of the first batch, scaled to hold it), "ball"
    (identity), or "sensitivity" (the centre's linearised image of the ball)."""
    center: str = "nominal"
    """"nominal" (the trajectory from c0) or "mean" (the first batch's mean)."""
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
        """max_samples rounded up to whole batches."""
        return -(-self.max_samples // self.batch_size) * self.batch_size


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeReport:
    """What a tube computation did; `metadata()` is stored in the tube file."""

    samples: int
    """Samples used (whole batches)."""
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


def _build(system: ClosedLoop, config: GoTubeConfig, compiled: _Compiled):
    n = system.state_dim
    r0 = float(config.radius)
    c0 = jnp.asarray(system.center0)
    chunk = min(config.jacobian_chunk, config.batch_size)

    def initial_states(key):
        return c0 + r0 * sample_sphere(key, config.batch_size, n)

    rollouts = compiled.counted(lambda x0: jax.vmap(system.trajectory)(x0))

    def distances(center, metric, ys):  # ys (T, m) -> (T,)
        return jnp.linalg.norm(jnp.einsum("tij,tj->ti", metric, ys - center), axis=-1)

    def evaluate(center, metric, x0):
        """x0 (B, n) -> distances (B, T), stretching (B, T), outputs (B, T, m)."""
        if config.bound == "order":
            ys = jax.vmap(system.trajectory)(x0)
            d = jax.vmap(distances, in_axes=(None, None, 0))(center, metric, ys)
            return d, jnp.zeros_like(d), ys

        def one(x):
            # has_aux returns the trajectory itself along with its Jacobian (T, m, n).
            jac, ys = jax.jacfwd(lambda z: (system.trajectory(z),) * 2, has_aux=True)(x)
            return distances(center, metric, ys), _stretching(metric, jac), ys

        return jax.lax.map(one, x0, batch_size=chunk)

    def coverage(x0, dist, lam, valid):
        """Stored samples x0 (S, n), dist/lam (S, T), valid (S,) -> coverage (T,), mbar (T,)."""
        count = jnp.sum(valid)
        mbar = jnp.max(jnp.where(valid[:, None], dist, -jnp.inf), axis=0)
        if config.bound == "order":
            return jnp.full(dist.shape[1], 1.0) - (1.0 - config.gamma) ** count, mbar
        # Disjoint pairs (2k, 2k+1): both valid, since batches are even and filled in order.
        pair_valid = valid[0::2] & valid[1::2]
        gap = jnp.linalg.norm(x0[0::2] - x0[1::2], axis=-1)
        quotient = jnp.abs(lam[0::2] - lam[1::2]) / jnp.where(gap > 0, gap, jnp.inf)[:, None]
        dlam = jnp.max(jnp.where(pair_valid[:, None], quotient, 0.0), axis=0)
        radius = cap_radius(config.mu * mbar - dist, lam, dlam, 2.0 * r0)
        caps = jnp.where(valid[:, None], cap_fraction(radius, r0, n), 0.0)
        uncovered = jnp.exp(jnp.sum(jnp.log1p(-jnp.minimum(caps, 1.0)), axis=0))
        return math.sqrt(1.0 - config.gamma) * (1.0 - uncovered), mbar

    return initial_states, rollouts, compiled.counted(evaluate), compiled.counted(coverage)


def _center_and_metric(system, config, rollouts, first_x0):
    c0 = jnp.asarray(system.center0)
    first = rollouts(first_x0)  # (B, T, m)
    if config.center == "nominal":
        center = jax.jit(system.trajectory)(c0)
    else:
        center = jnp.mean(first, axis=0)
    horizon, m = center.shape
    if config.metric == "ball":
        metric = jnp.broadcast_to(jnp.eye(m, dtype=jnp.float32), (horizon, m, m))
    elif config.metric == "pca":
        metric = jax.jit(jax.vmap(pca_metric, in_axes=(1, None)), static_argnums=1)(
            first - center[None], config.metric_floor)
    else:
        jacobian = jax.jit(jax.jacfwd(system.trajectory))(c0)  # (T, m, n)
        metric = jax.vmap(sensitivity_metric, in_axes=(0, None, None))(jacobian, config.radius, config.metric_floor)
    return center, metric


def compute_tube(system: ClosedLoop, config: GoTubeConfig | None = None, *, key: jax.Array,
                 progress_fn: Callable[[int, dict], None] | None = None) -> tuple[Tube, TubeReport]:
    """Build the tube of `system` under `config`; return (tube, report).

    `progress_fn(samples, {"coverage": min over steps, "worst_step": t,
    "batches": k})` is called on the host after every batch. Emits a
    CoverageWarning (and returns the tube, report.converged False) when
    max_samples runs out first.
    """
    config = config or GoTubeConfig()
    start = time.perf_counter()
    compiled = _Compiled()
    initial_states, rollouts, evaluate, coverage = _build(system, config, compiled)
    capacity, batch = config.capacity, config.batch_size
    key, first_key = jax.random.split(key)
    first_x0 = initial_states(first_key)
    center, metric = _center_and_metric(system, config, rollouts, first_x0)
    horizon, m = center.shape

    x0_all = jnp.zeros((capacity, system.state_dim), jnp.float32)
    dist_all = jnp.zeros((capacity, horizon), jnp.float32)
    lam_all = jnp.zeros((capacity, horizon), jnp.float32)
    farthest = np.zeros((horizon, m), np.float32)
    best = np.full(horizon, -np.inf)
    target = 1.0 - config.gamma if config.bound == "lipschitz" else 1.0 - config.delta
    batches, cover = 0, np.zeros(horizon)
    while batches * batch < capacity:
        x0 = first_x0 if batches == 0 else initial_states(jax.random.fold_in(key, batches))
        dist, lam, ys = evaluate(center, metric, x0)
        rows = slice(batches * batch, (batches + 1) * batch)
        x0_all, dist_all, lam_all = x0_all.at[rows].set(x0), dist_all.at[rows].set(dist), lam_all.at[rows].set(lam)
        batches += 1
        valid = jnp.arange(capacity) < batches * batch
        cover_j, _ = coverage(x0_all, dist_all, lam_all, valid)
        cover = np.asarray(cover_j, np.float64)
        dist_np = np.asarray(dist)
        arg = dist_np.argmax(axis=0)
        better = dist_np[arg, np.arange(horizon)] > best
        best = np.where(better, dist_np[arg, np.arange(horizon)], best)
        farthest[better] = np.asarray(ys)[arg[better], np.flatnonzero(better)]
        if progress_fn is not None:
            progress_fn(batches * batch, {"coverage": float(cover.min()), "worst_step": int(cover.argmin()),
                                          "batches": batches})
        if cover.min() >= target:
            break

    mbar = np.maximum(best, 0.0)
    radius = np.maximum(config.mu * mbar, 1e-12).astype(np.float32)
    converged = bool(cover.min() >= target)
    if not converged:
        warnings.warn(
            f"max_samples = {config.max_samples} reached with coverage {cover.min():.4f} at step "
            f"{int(cover.argmin())} (target {target:.4f}); the tube holds each fresh trajectory with "
            f"the probability reached, not 1 - gamma = {1 - config.gamma:.4f}", CoverageWarning, stacklevel=2)
    tube = Tube(t=jnp.asarray(system.times()), center=jnp.asarray(center, jnp.float32),
                metric=jnp.asarray(metric, jnp.float32), radius=jnp.asarray(radius))
    report = TubeReport(samples=batches * batch, batches=batches, coverage=cover, converged=converged,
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
