"""The GoTube engine: samplers, caps, exact radii of linear systems, joint and per-step radii, fixed shapes, warnings."""

import math

import warnings
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from tubedagger.tube import ratio, validate_tube
from tubedagger.tube.gotube import (
    CoverageWarning,
    GoTubeConfig,
    cap_fraction,
    cap_radius,
    compute_tube,
    pca_metric,
    sample_ball,
    sample_sphere,
)
from tubedagger.tube.systems import ClosedLoop, env_closed_loop, linear_closed_loop, ode_closed_loop, van_der_pol

LIPSCHITZ = dict(bound="lipschitz", statement="per-step", initial_set="sphere")
"""GoTube's own setting: sphere starts, Lipschitz caps, one statement per step."""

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


def test_ball_sampler_is_uniform_in_the_volume(key):
    """|u|^n is uniform on (0, 1) for u uniform in the unit ball of R^n; directions stay uniform."""
    n, num = 5, 20000
    x = np.asarray(sample_ball(key, num, n), np.float64)
    radius = np.linalg.norm(x, axis=1)
    assert radius.max() <= 1.0 + 1e-6
    assert scipy.stats.kstest(radius**n, "uniform").pvalue > 1e-3
    assert np.abs(x.mean(axis=0)).max() < 5 * math.sqrt(1 / (n + 2) / num)  # E x_k^2 = 1/(n+2)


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
    config = GoTubeConfig(metric="ball", batch_size=64, radius=0.1, mu=1.1, **LIPSCHITZ)
    tube, report = compute_tube(system, config, key=key)
    assert report.converged and report.min_coverage >= 1 - config.gamma
    exact = analytic_radius(MATRIX, 20, 0.1, 1.1)
    np.testing.assert_allclose(np.asarray(tube.radius), exact, rtol=2e-3)
    # The centre is the nominal trajectory M^t c0.
    np.testing.assert_allclose(np.asarray(tube.center[5]), np.linalg.matrix_power(MATRIX, 5) @ [1.0, 2.0], rtol=1e-5)


def test_sensitivity_metric_is_exact_for_linear_systems(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=10)
    tube, _ = compute_tube(system, GoTubeConfig(metric="sensitivity", batch_size=64, mu=1.1), key=key)
    # Every sample lies on the boundary of the linearised ellipsoid: radius = mu.
    np.testing.assert_allclose(np.asarray(tube.radius), 1.1, rtol=1e-4)


def test_farthest_sample_sits_at_one_over_mu(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=8)
    tube, report = compute_tube(system, GoTubeConfig(metric="pca", batch_size=32, statement="per-step", mu=1.1),
                                  key=key)
    ratios = jax.vmap(lambda t, y: ratio(tube, t, y))(jnp.arange(8), jnp.asarray(report.farthest))
    np.testing.assert_allclose(np.asarray(ratios), 1 / 1.1, rtol=1e-4)
    # Joint: one score per trajectory, so only the step where the largest score is reached touches 1 / mu.
    tube, report = compute_tube(system, GoTubeConfig(metric="pca", batch_size=32, mu=1.1), key=key)
    ratios = np.asarray(jax.vmap(lambda t, y: ratio(tube, t, y))(jnp.arange(8), jnp.asarray(report.farthest)))
    assert ratios.max() == pytest.approx(1 / 1.1, rel=1e-4) and (ratios <= 1 / 1.1 + 1e-5).all()


def test_vectorised_tube_equals_a_python_loop(key):
    """One batch of 6 samples; radii and centres recomputed sample by sample, step by step."""
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=5)
    config = GoTubeConfig(metric="ball", batch_size=6, max_samples=6, mu=1.3, radius=0.2, statement="per-step")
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


@pytest.mark.parametrize("mu, factor", [(1.3, {"claim": 1.3, "max": 1.3}), (None, {"claim": 1.0, "max": 1.1})])
@pytest.mark.parametrize("joint_scale, quantile, batch", [("probe", "max", 6), ("calibrated", "claim", 64)])
def test_joint_tube_equals_a_python_loop(key, joint_scale, quantile, batch, mu, factor):
    """The joint radius: mu * the rank-k joint score S_(k) (k = N for "max") times s_t, with s_t the probe's
    largest distance ("probe") or the calibration batch's (1 - gamma)-quantile ("calibrated"). Without a mu,
    a "claim" tube's radius is the order statistic the claim needs, not more (mu 1.0); a "max" tube's is the
    paper's 1.1 times the largest."""
    from tubedagger.tube.gotube import CALIBRATION_STREAM
    from tubedagger.tube.order import claim_rank

    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=5)
    config = GoTubeConfig(metric="ball", batch_size=batch, max_samples=batch, mu=mu, radius=0.2,
                          joint_scale=joint_scale, quantile=quantile)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CoverageWarning)  # 6 samples do not converge; not the point here
        tube, report = compute_tube(system, config, key=key)

    def distances(starts):
        out = np.zeros((len(starts), 5))
        for i, x in enumerate(starts):
            centre = np.array([1.0, 2.0])
            for t in range(5):
                out[i, t] = np.linalg.norm(x - centre)
                x, centre = MATRIX @ x, MATRIX @ centre
        return out

    def batch_of(k):
        return np.asarray([1.0, 2.0]) + 0.2 * np.asarray(sample_sphere(k, batch, 2))

    if joint_scale == "probe":
        probe = batch_of(jax.random.fold_in(key, 0))
        probe[0] = [1.0, 2.0]  # the probe's row 0 is c0 itself
        scale = distances(probe).max(axis=0)
    else:
        calibration = batch_of(jax.random.fold_in(jax.random.fold_in(key, CALIBRATION_STREAM), 0))
        scale = np.quantile(distances(calibration), 0.8, axis=0)
    scores = np.sort((distances(batch_of(jax.random.fold_in(key, 1))) / scale).max(axis=1))
    k = batch if quantile == "max" else claim_rank(batch, 0.2, 1e-3)[0]
    assert (k < batch) == (quantile == "claim")
    np.testing.assert_allclose(np.asarray(tube.radius), factor[quantile] * scores[k - 1] * scale, rtol=1e-5)
    assert config.mu_used == factor[quantile]
    assert report.joint_quantile == pytest.approx(scores[k - 1], rel=1e-5)
    assert report.order_rank == k


def test_joint_radii_hold_the_per_step_radii(key):
    """Same samples: the joint tube contains the per-step tube at every step (it bounds every step at once)."""
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=12)
    radii = {}
    for statement in ("joint", "per-step"):
        tube, _ = compute_tube(system, GoTubeConfig(metric="pca", batch_size=64, statement=statement), key=key)
        radii[statement] = np.asarray(tube.radius)
    assert (radii["joint"] >= radii["per-step"] * (1 - 1e-6)).all() and (radii["joint"] > radii["per-step"]).any()


def test_a_trajectory_of_the_wrong_shape_is_named(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=5)
    wrong = ClosedLoop(name="short", center0=system.center0, horizon=6, dt=1.0, trajectory=system.trajectory,
                       coordinates="state", flow=True)
    for bound in ("order", "lipschitz"):
        with pytest.raises(ValueError, match=r"'short': trajectory gives shape \(5, 2\), expected "
                                             r"\(horizon, output_dim\) = \(6, 2\)"):
            compute_tube(wrong, GoTubeConfig(bound=bound, batch_size=8, initial_set="sphere"), key=key)


def test_diverging_rollouts_are_an_error_not_a_nan_tube(key):
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=6)
    blows_up = ClosedLoop(name="blows-up", center0=system.center0, horizon=6, dt=1.0, coordinates="state",
                          trajectory=lambda x0: system.trajectory(x0).at[4:].multiply(jnp.nan))
    with pytest.raises(ValueError, match=r"'blows-up': rollouts of the probe batch are not finite from step 4 on"):
        compute_tube(blows_up, GoTubeConfig(bound="order", batch_size=8), key=key)


def test_compilations_do_not_grow_with_horizon_or_batches(key):
    counts = []
    for horizon, gamma in [(5, 0.2), (40, 0.2), (40, 0.02)]:
        system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=horizon)
        config = GoTubeConfig(metric="ball", batch_size=8, max_samples=4096, gamma=gamma, **LIPSCHITZ)
        tube, report = compute_tube(system, config, key=key)
        counts.append((report.compilations, report.batches))
    assert {c for c, _ in counts} == {2}, counts  # sampling and rollouts, once each (caps: on the host)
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
        _, report = compute_tube(system, GoTubeConfig(batch_size=16, max_samples=32, metric="ball", **LIPSCHITZ),
                                 key=key)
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


@pytest.mark.parametrize("field, value", [
    ("gamma", 1.0), ("gamma", 0.0), ("gamma", float("nan")), ("mu", 0.99), ("radius", 0.0), ("batch_size", 7),
    ("batch_size", 64.0), ("batch_size", True), ("metric", "box"), ("bound", "hoeffding"), ("center", "median"),
    ("delta", 0.0), ("delta", 1.0), ("initial_set", "cube"), ("statement", "union")])
def test_bad_settings_name_the_value(field, value):
    with pytest.raises(ValueError, match=rf"^{field} = .*; it must be "):
        GoTubeConfig(**{field: value})


def test_initial_sets_the_system_cannot_have_are_refused(key, nav2d):
    linear = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=4)
    assert linear.initial_sets == ("sphere", "ball") and linear.default_initial_set == "sphere"
    with pytest.raises(ValueError, match=r"initial_set = 'reset': system 'linear' has no reset distribution; "
                                         r"allowed for it: sphere, ball"):
        compute_tube(linear, GoTubeConfig(initial_set="reset", batch_size=8), key=key)
    with pytest.raises(ValueError, match="initial_set = 'ball' is not a sphere"):
        compute_tube(linear, GoTubeConfig(bound="lipschitz", initial_set="ball", batch_size=8), key=key)
    env_system = env_closed_loop(nav2d, lambda obs, k: jnp.zeros(2), horizon=3, env_name="nav2d")
    assert env_system.default_initial_set == "reset" and not env_system.flow
    with pytest.raises(ValueError, match="bound = 'lipschitz' needs a flow .* use bound = 'order'"):
        compute_tube(env_system, GoTubeConfig(bound="lipschitz", initial_set="sphere", batch_size=8), key=key)


def test_lipschitz_joint_coverage_is_below_per_step(key):
    """Joint caps are the smallest cap over a sample's steps, so they cover no more than any step's."""
    system = linear_closed_loop(MATRIX, [1.0, 2.0], horizon=10)
    bounds = {}
    for statement in ("joint", "per-step"):
        config = GoTubeConfig(metric="ball", batch_size=16, max_samples=16, bound="lipschitz", statement=statement)
        with pytest.warns(CoverageWarning) if statement == "joint" else warnings_allowed():
            _, report = compute_tube(system, config, key=key)
        bounds[statement] = report.coverage
    assert np.ptp(bounds["joint"]) == 0 and bounds["joint"][0] <= bounds["per-step"].min() + 1e-12


def warnings_allowed():
    import contextlib
    import warnings

    context = warnings.catch_warnings()

    @contextlib.contextmanager
    def allow():
        with context:
            warnings.simplefilter("ignore", CoverageWarning)
            yield

    return allow()


def test_mu_one_is_accepted_for_the_order_bound_only():
    assert GoTubeConfig(mu=1.0).mu == 1.0  # the paper's appendix table
    assert GoTubeConfig(bound="lipschitz", statement="per-step", initial_set="sphere").mu_used == 1.1
    with pytest.raises(ValueError, match=r"mu = 1.0.*> 1 for bound 'lipschitz'"):
        GoTubeConfig(mu=1.0, bound="lipschitz", statement="per-step", initial_set="sphere")
    with pytest.raises(ValueError, match=r"mu = 0.9"):
        GoTubeConfig(mu=0.9)


@pytest.mark.parametrize("bound", ["order", "lipschitz"])
def test_an_ode_tube_kept_on_disk_is_rebuilt_untraced_and_the_same(key, tmp_path, bound):
    """A system with a program_id keeps its compiled programs in `store`: a second build traces, lowers
    and compiles nothing and gives the very same tube as the first and as a build that keeps nothing.

    Each run of the test has programs of its own (a radius from its folder's name): a program that an
    earlier build or test session put in the persistent compilation cache (on in tests, see conftest) is
    rightly not kept (`tubedagger.programs.export.kept_executable`)."""
    radius = 0.04 + 1e-7 * (zlib.crc32(str(tmp_path).encode()) % 100_000)
    config = GoTubeConfig(batch_size=16, gamma=0.2, radius=radius, bound=bound, statement="per-step",
                          initial_set="sphere")
    builds = [compute_tube(van_der_pol(duration=0.5, dt=0.05), config, key=key, store=store)
              for store in (tmp_path, tmp_path, None)]
    assert [report.compilations for _, report in builds] == [2, 0, 2]
    assert len(list(tmp_path.glob("tube-*.jaxexe"))) == 2
    (first, _), *others = builds
    for tube, _ in others:
        for name in ("center", "metric", "radius"):
            np.testing.assert_array_equal(np.asarray(getattr(tube, name)), np.asarray(getattr(first, name)))
    # A system without a program_id (a vector field it cannot name) keeps nothing.
    unnamed = ode_closed_loop(lambda x: -x, [1.0, 0.5], horizon=5, dt=0.1, name="decay")
    assert unnamed.program_id is None
    compute_tube(unnamed, config, key=key, store=tmp_path / "unnamed")
    assert not (tmp_path / "unnamed").exists()
