"""The GoTube engine: sampler, caps, exact radii of linear systems, fixed shapes, warnings."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.tube import ratio, validate_tube
from tubedagger.tube.gotube import (
    CoverageWarning,
    GoTubeConfig,
    cap_fraction,
    cap_radius,
    compute_tube,
    pca_metric,
    sample_sphere,
)
from tubedagger.tube.systems import ClosedLoop, linear_closed_loop

ROTATION = 0.3
MATRIX = 0.95 * np.array([[math.cos(ROTATION), -math.sin(ROTATION)],
                          [math.sin(ROTATION), math.cos(ROTATION)]]) @ np.diag([1.1, 0.8])


def analytic_radius(matrix, horizon, r0, mu):
    """mu * r0 * sigma_max(M^t): the exact largest distance on the image of the sphere."""
    return np.array([mu * r0 * np.linalg.norm(np.linalg.matrix_power(matrix, t), 2) for t in range(horizon)])


def test_sampler_is_uniform_on_the_sphere(key):
    n, num = 12, 20000
    x = np.asarray(sample_sphere(key, num, n), np.float64)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, rtol=1e-5)
    # E[x_k^2] = 1/n; Var(x_k^2) = 3/(n(n+2)) - 1/n^2, so 5 standard errors:
    tolerance = 5 * math.sqrt((3 / (n * (n + 2)) - 1 / n**2) / num)
    np.testing.assert_array_less(np.abs((x**2).mean(axis=0) - 1 / n), tolerance)
    # Uncorrelated coordinates (Var(x_j x_k) = 1/(n(n+2))) and a zero mean (Var(x_k) = 1/n),
    # each within 5 standard errors.
    off_diagonal = (x.T @ x / num)[~np.eye(n, dtype=bool)]
    assert np.abs(off_diagonal).max() < 5 / math.sqrt(n * (n + 2) * num)
    assert np.abs(x.mean(axis=0)).max() < 5 / math.sqrt(n * num)


def test_cap_fraction_matches_closed_forms():
    theta = np.linspace(0.05, 3.0, 12)
    chord = 2 * np.sin(theta / 2)  # unit sphere
    # Circle (n = 2): the arc within angle theta on each side is theta / pi.
    np.testing.assert_allclose(cap_fraction(jnp.asarray(chord), 1.0, 2), theta / np.pi, rtol=1e-4)
    # Sphere in R^3 (Archimedes): (1 - cos theta) / 2.
    np.testing.assert_allclose(cap_fraction(jnp.asarray(chord), 1.0, 3), (1 - np.cos(theta)) / 2, rtol=1e-4, atol=1e-7)
    assert float(cap_fraction(jnp.asarray(2.0), 1.0, 5)) == pytest.approx(1.0)


def test_cap_radius_stable_form():
    slack, lam, dlam = jnp.asarray([0.5, 0.2, 0.0]), jnp.asarray([2.0, 0.5, 1.0]), jnp.asarray([3.0, 0.0, 4.0])
    textbook = (-lam + jnp.sqrt(lam**2 + 4 * dlam * slack)) / (2 * dlam)
    radius = cap_radius(slack, lam, dlam, 10.0)
    np.testing.assert_allclose(radius[0], textbook[0], rtol=1e-6)
    # dlam = 0 (linear): the textbook form is 0/0, the root is slack / lam.
    assert float(radius[1]) == pytest.approx(0.4)
    assert float(radius[2]) == 0.0  # no slack, no cap
    # No stretching at all: the cap is the whole sphere (clipped to the limit).
    assert float(cap_radius(jnp.asarray(0.1), jnp.asarray(0.0), jnp.asarray(0.0), 0.2)) == pytest.approx(0.2)


def test_linear_system_terminates_with_the_analytic_radius(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=20)
    config = GoTubeConfig(metric="ball", batch_size=64, radius=0.1, mu=1.1)
    tube, report = compute_tube(system, config, key=key)
    assert report.converged and report.min_coverage >= 1 - config.gamma
    exact = analytic_radius(MATRIX, 20, 0.1, 1.1)
    np.testing.assert_allclose(np.asarray(tube.radius), exact, rtol=2e-3)
    # The centre is the nominal trajectory M^t c0.
    np.testing.assert_allclose(np.asarray(tube.center[5]), np.linalg.matrix_power(MATRIX, 5) @ [1.0, 2.0], rtol=1e-5)


def test_sensitivity_metric_is_exact_for_linear_systems(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=10)
    tube, _ = compute_tube(system, GoTubeConfig(metric="sensitivity", batch_size=64), key=key)
    # Every sample lies on the boundary of the linearised ellipsoid: radius = mu.
    np.testing.assert_allclose(np.asarray(tube.radius), 1.1, rtol=1e-4)


def test_farthest_sample_sits_at_one_over_mu(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=8)
    tube, report = compute_tube(system, GoTubeConfig(metric="pca", batch_size=32), key=key)
    ratios = jax.vmap(lambda t, y: ratio(tube, t, y))(jnp.arange(8), jnp.asarray(report.farthest))
    np.testing.assert_allclose(np.asarray(ratios), 1 / 1.1, rtol=1e-4)


def test_vectorised_tube_equals_a_python_loop(key):
    """One batch of 6 samples; radii and centres recomputed sample by sample, step by step."""
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=5)
    config = GoTubeConfig(metric="ball", batch_size=6, max_samples=6, mu=1.3, radius=0.2)
    with pytest.warns(CoverageWarning):
        tube, _ = compute_tube(system, config, key=key)
    first_key = jax.random.fold_in(key, 1)  # counted batch k samples with fold_in(key, k); 0 is the probe
    starts = np.asarray([1.0, 2.0]) + 0.2 * np.asarray(sample_sphere(first_key, 6, 2))
    largest = np.zeros(5)
    for x in starts:
        centre = np.array([1.0, 2.0])
        for t in range(5):
            largest[t] = max(largest[t], np.linalg.norm(x - centre))
            x, centre = MATRIX @ x, MATRIX @ centre
    np.testing.assert_allclose(np.asarray(tube.radius), 1.3 * largest, rtol=1e-5)


def test_a_trajectory_of_the_wrong_shape_is_named(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=5)
    wrong = ClosedLoop(name="short", center0=system.center0, horizon=6, dt=1.0, trajectory=system.trajectory,
                       coordinates="state")
    for bound in ("order", "lipschitz"):
        with pytest.raises(ValueError, match=r"'short': trajectory gives shape \(5, 2\), expected "
                                             r"\(horizon, output_dim\) = \(6, 2\)"):
            compute_tube(wrong, GoTubeConfig(bound=bound, batch_size=8), key=key)


def test_diverging_rollouts_are_an_error_not_a_nan_tube(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=6)
    blows_up = ClosedLoop(name="blows-up", center0=system.center0, horizon=6, dt=1.0, coordinates="state",
                          trajectory=lambda x0: system.trajectory(x0).at[4:].multiply(jnp.nan))
    with pytest.raises(ValueError, match=r"'blows-up': rollouts of batch 1 are not finite from step 4 on"):
        compute_tube(blows_up, GoTubeConfig(bound="order", batch_size=8), key=key)


def test_compilations_do_not_grow_with_horizon_or_batches(key):
    counts = []
    for horizon, gamma in [(5, 0.2), (40, 0.2), (40, 0.02)]:
        system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=horizon)
        tube, report = compute_tube(system, GoTubeConfig(metric="ball", batch_size=8, max_samples=4096, gamma=gamma),
                                    key=key)
        counts.append((report.compilations, report.batches))
    assert {c for c, _ in counts} == {3}, counts  # rollouts, evaluate, coverage: once each
    assert counts[2][1] > 1, "the strict gamma should need several batches"


def test_order_bound_uses_the_order_statistics_sample_size(key):
    config = GoTubeConfig(bound="order", gamma=0.2, delta=1e-3, batch_size=8, metric="ball")
    tube, report = compute_tube(linear_closed_loop(MATRIX, [1.0, 2.0], horizon=4), config, key=key)
    needed = math.ceil(math.log(1e-3) / math.log(0.8))  # 31 samples
    assert report.samples == 8 * math.ceil(needed / 8)
    np.testing.assert_allclose(report.coverage, 1 - 0.8 ** report.samples, rtol=1e-6)


def test_max_samples_ends_with_a_warning_stating_the_coverage(key):
    system = linear_closed_loop(np.eye(4) * 1.01, np.ones(4), horizon=3)
    with pytest.warns(CoverageWarning, match=r"coverage 0\.\d+ at step"):
        _, report = compute_tube(system, GoTubeConfig(batch_size=16, max_samples=32, metric="ball"), key=key)
    assert not report.converged and report.samples == 32


def test_pca_metric_floors_constant_directions(key):
    """An output that never moves gets the floor width, so the metric stays well-conditioned."""
    def trajectory(x0):
        ys = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=6).trajectory(x0)
        return jnp.concatenate([ys, jnp.ones((6, 1))], axis=1)

    system = ClosedLoop(name="padded", center0=np.array([1.0, 2.0]), horizon=6, dt=1.0, trajectory=trajectory,
                        coordinates="state")
    tube, _ = compute_tube(system, GoTubeConfig(batch_size=32), key=key)
    validate_tube(tube)
    conditions = np.linalg.cond(np.asarray(tube.metric, np.float64))
    assert conditions.max() <= (1 / 2e-3) ** 2 * 1.01


def test_pca_metric_puts_all_offsets_in_the_unit_ball(key):
    offsets = jax.random.normal(key, (200, 3)) * jnp.asarray([3.0, 1.0, 0.1])
    norms = jnp.linalg.norm(offsets @ pca_metric(offsets, 2e-3), axis=-1)
    assert float(norms.max()) == pytest.approx(1.0, rel=1e-5)


@pytest.mark.parametrize("field, value", [("gamma", 1.0), ("mu", 1.0), ("radius", 0.0), ("batch_size", 7),
                                          ("metric", "box"), ("bound", "hoeffding"), ("center", "median")])
def test_bad_settings_name_the_value(field, value):
    with pytest.raises(ValueError, match=field):
        GoTubeConfig(**{field: value})
