"""Exact per-step geometry between tubes: containment and box intersection.

Containment. E1 = {x : ||A1 (x - c1)|| <= r1} lies in E2 = {x : ||A2 (x -
c2)|| <= r2} iff max over E1 of ||A2 (x - c2)|| / r2 <= 1. With x = c1 + r1
A1^{-1} u, ||u|| <= 1, this is the trust-region problem

    max_{||u|| <= 1} ||M u + d||^2,   M = (r1 / r2) A2 A1^{-1},   d = A2 (c1 - c2) / r2,

a convex quadratic maximised over the unit ball. It has no duality gap
(S-lemma), and its Lagrange dual is one-dimensional: with M^T M = W diag(h)
W^T and g = W^T M^T d (so g_i^2 = h_i (U^T d)_i^2 from M M^T = U diag(h) U^T),

    max = min_{lambda >= h_max} D(lambda),  D(lambda) = lambda + ||d||^2 + sum_i g_i^2 / (lambda - h_i).

D is convex; its minimiser solves the secular equation sum_i g_i^2 / (lambda
- h_i)^2 = 1, or is lambda = h_max in the "hard case" (g orthogonal to the
top eigenvectors, and the sum <= 1 there). Bisection on the secular
equation, kept on the side where it is <= 1, converges to float64
resolution in either case; every lambda >= h_max gives an upper bound D, so
the reported maximum never understates the truth beyond rounding.

Box intersection. The projection of E = {x : (x - c)^T Q^{-1} (x - c) <= 1},
Q = r^2 (A^T A)^{-1}, onto the first k coordinates is the ellipsoid with
shape matrix Q_k = Q[:k, :k]. It meets a box iff min over the box of (y -
c_k)^T Q_k^{-1} (y - c_k) <= 1: with Q_k = L L^T this is the
bounded-variable least-squares problem min ||L^{-1} y - L^{-1} c_k||^2, solved
exactly (finite active-set method) by scipy's BVLS.

Everything runs on the host in float64.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg
import scipy.optimize

from tubedagger.tube.tube import Tube

_MAX_BISECTIONS = 2200  # enough to reach float64 resolution from any bracket


@dataclasses.dataclass(frozen=True, kw_only=True)
class CertifyReport:
    """Per-step containment of an imitator tube in an expert tube.

    Attributes:
      steps_checked: T.
      contained: (T,) bool, slice s of the imitator inside slice s of the expert.
      margin: (T,) float64, 1 - max over imitator slice of the expert ratio:
        > 0 strictly inside, 0 touching, < 0 crossing.
      first_violation: the first step not contained, or None.
      all_contained: every step contained.
    """

    steps_checked: int
    contained: np.ndarray
    margin: np.ndarray
    first_violation: int | None
    all_contained: bool


def _secular(lam: np.ndarray, h: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """sum_i g2_i / (lam - h_i)^2 for lam (T,) > max h, h and g2 (T, n); shape (T,)."""
    return np.sum(g2 / (lam[:, None] - h) ** 2, axis=1)


def _trust_region_max(m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """max_{||u|| <= 1} ||M u + d||^2 for M (T, n, n), d (T, n); shape (T,)."""
    # M M^T = U diag(h) U^T shares h with M^T M, and g_i^2 = h_i (U^T d)_i^2. eigh is
    # several times faster than an SVD; squaring only costs absolute accuracy
    # ~eps * h_max in h, which lambda >= h_max absorbs.
    h, u = np.linalg.eigh(m @ np.swapaxes(m, 1, 2))
    h = np.maximum(h, 0.0)
    g2 = h * np.einsum("tji,tj->ti", u, d) ** 2
    h_max = h.max(axis=1)
    lo = h_max
    # phi(h_max + ||g||) <= ||g||^2 / ||g||^2 = 1; nextafter keeps hi > lo.
    hi = np.maximum(h_max + np.sqrt(g2.sum(axis=1)), np.nextafter(h_max, np.inf))
    for _ in range(_MAX_BISECTIONS):
        mid = 0.5 * (lo + hi)
        active = (mid > lo) & (mid < hi)
        if not active.any():
            break
        above = _secular(np.where(active, mid, hi), h, g2) > 1.0
        lo = np.where(active & above, mid, lo)
        hi = np.where(active & ~above, mid, hi)
    return hi + np.sum(d**2, axis=1) + np.sum(g2 / (hi[:, None] - h), axis=1)


def _containment_margin(c1, a1, r1, c2, a2, r2) -> np.ndarray:
    """Margins, shape (T,), of slices E1 inside E2; arguments batched as (T, n), (T, n, n), (T,)."""
    # M = A2 A1^{-1} without forming the inverse: solve A1^T M^T = A2^T.
    m = np.swapaxes(np.linalg.solve(np.swapaxes(a1, 1, 2), np.swapaxes(a2, 1, 2)), 1, 2)
    m = m * (r1 / r2)[:, None, None]
    d = np.einsum("tij,tj->ti", a2, c1 - c2) / r2[:, None]
    return 1.0 - np.sqrt(_trust_region_max(m, d))


def _as_ellipsoid(c, a, r, which: str) -> tuple[np.ndarray, np.ndarray, float]:
    c, a, r = np.asarray(c, np.float64), np.asarray(a, np.float64), float(r)
    if c.ndim != 1 or a.shape != (c.size, c.size):
        raise ValueError(f"E{which}: centre shape {c.shape} and metric shape {a.shape}; expected (n,) and (n, n)")
    if not (np.isfinite(c).all() and np.isfinite(a).all() and np.isfinite(r) and r > 0):
        raise ValueError(f"E{which}: centre, metric and radius must be finite and the radius > 0 (radius {r})")
    return c, a, r


def ellipsoid_contained(c1, A1, r1, c2, A2, r2, *, tol: float = 1e-9) -> tuple[bool, float]:
    """Whether E1 = {x : ||A1 (x - c1)|| <= r1} is a subset of E2 = {x : ||A2 (x - c2)|| <= r2}.

    Centres (n,), invertible metrics (n, n), radii > 0. Returns (contained,
    margin) with margin = 1 - max_{x in E1} ||A2 (x - c2)|| / r2 (positive
    strictly inside, 0 touching, negative crossing) and contained = margin
    >= -tol. Exact up to float64 rounding (see the module docstring).
    """
    c1, a1, r1 = _as_ellipsoid(c1, A1, r1, "1")
    c2, a2, r2 = _as_ellipsoid(c2, A2, r2, "2")
    if c1.size != c2.size:
        raise ValueError(f"E1 has dim {c1.size} and E2 dim {c2.size}; they must match")
    margin = float(_containment_margin(c1[None], a1[None], np.array([r1]), c2[None], a2[None], np.array([r2]))[0])
    return margin >= -tol, margin


def _host(tube: Tube) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(np.asarray(getattr(tube, name), np.float64) for name in ("center", "metric", "radius"))


def certify(imitator: Tube, expert: Tube, *, tol: float = 1e-9) -> CertifyReport:
    """Check, step by step, that each imitator slice lies inside the expert slice.

    Both tubes need the same horizon T and dim n. A step counts as contained
    when its margin (see `ellipsoid_contained`) is >= -tol.
    """
    if imitator.horizon != expert.horizon or imitator.dim != expert.dim:
        raise ValueError(f"imitator tube has (horizon, dim) = ({imitator.horizon}, {imitator.dim}), "
                         f"expert tube ({expert.horizon}, {expert.dim}); they must match")
    margin = _containment_margin(*_host(imitator), *_host(expert))
    contained = margin >= -tol
    violations = np.flatnonzero(~contained)
    return CertifyReport(
        steps_checked=imitator.horizon,
        contained=contained,
        margin=margin,
        first_violation=int(violations[0]) if violations.size else None,
        all_contained=bool(contained.all()),
    )


def _check_boxes(boxes, dim: int) -> tuple[np.ndarray, np.ndarray]:
    boxes = np.asarray(boxes, np.float64)
    if boxes.ndim != 2 or boxes.shape[1] % 2 or not 0 < boxes.shape[1] // 2 <= dim:
        raise ValueError(f"boxes have shape {boxes.shape}; expected (B, 2k) with 1 <= k <= n = {dim}")
    if not np.isfinite(boxes).all():
        row, column = (int(i) for i in np.argwhere(~np.isfinite(boxes))[0])
        raise ValueError(f"box {row} = {boxes[row].tolist()} has entry {column} = {float(boxes[row, column])}; "
                         "allowed: finite numbers")
    k = boxes.shape[1] // 2
    lo, hi = boxes[:, :k], boxes[:, k:]
    bad = np.flatnonzero((lo > hi).any(axis=1))
    if bad.size:
        raise ValueError(f"boxes[{bad[0]}] = {boxes[bad[0]].tolist()} has lo > hi; expected [lo_1..lo_k, hi_1..hi_k]")
    return lo, hi


def _projected_shape(metric: np.ndarray, radius: float, k: int) -> np.ndarray:
    """Q_k (k, k): the shape matrix of the slice projected onto the first k dims."""
    inverse_rows = np.linalg.solve(metric, np.eye(metric.shape[0]))[:k]  # (A^{-1})[:k]
    return radius**2 * inverse_rows @ inverse_rows.T


def _whitener(q_k: np.ndarray) -> np.ndarray:
    """G (k, k) with (y - c_k)^T Q_k^{-1} (y - c_k) = ||G (y - c_k)||^2."""
    cholesky = np.linalg.cholesky(q_k)
    return scipy.linalg.solve_triangular(cholesky, np.eye(q_k.shape[0]), lower=True)


def _box_distance(whitener: np.ndarray, center: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """min over the box [lo, hi] of ||G (y - c)||^2."""
    clipped = np.clip(center, lo, hi)
    value = float(np.sum((whitener @ (clipped - center)) ** 2))
    if value == 0.0:
        return value
    result = scipy.optimize.lsq_linear(whitener, whitener @ center, bounds=(lo, hi), method="bvls")
    return min(value, float(np.sum((whitener @ (np.clip(result.x, lo, hi) - center)) ** 2)))


def boxes_intersect(tube: Tube, boxes, *, tol: float = 1e-9) -> np.ndarray:
    """Whether each slice meets each axis-aligned box, bool (T, B).

    boxes: (B, 2k) rows [lo_1..lo_k, hi_1..hi_k] over the first k state
    dims, k <= n (nav2d walls (x_min, y_min, x_max, y_max) on the position).
    Exact, see the module docstring; touching counts as meeting (squared
    Mahalanobis distance <= 1 + tol).
    """
    center, metric, radius = _host(tube)
    lo, hi = _check_boxes(boxes, tube.dim)
    k = lo.shape[1]
    out = np.zeros((tube.horizon, lo.shape[0]), dtype=bool)
    for s in range(tube.horizon):
        q_k = _projected_shape(metric[s], radius[s], k)
        c = center[s, :k]
        # Skip boxes outside the projection's bounding box (c +- sqrt(diag Q_k)),
        # widened a little so rounding never drops a touching box.
        half_widths = np.sqrt(np.diag(q_k)) * (1.0 + tol) + tol
        reach = ((c - half_widths <= hi) & (lo <= c + half_widths)).all(axis=1)
        whitener = _whitener(q_k)
        for b in np.flatnonzero(reach):
            out[s, b] = _box_distance(whitener, c, lo[b], hi[b]) <= 1.0 + tol
    return out
