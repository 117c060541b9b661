"""Statistical check that computed tubes are right: fresh rollouts from new
uniform samples on the initial sphere lie in every slice with frequency at
least 1 - gamma, up to a binomial tolerance of 3 standard errors."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.experts import load_shipped_expert
from tubedagger.tube import ratio
from tubedagger.tube.gotube import CoverageWarning, GoTubeConfig, compute_tube, sample_sphere
from tubedagger.tube.systems import expert_closed_loop, van_der_pol

FRESH = 1000


def inside_fraction(system, tube, config, key):
    """Per-step fraction (T,) of FRESH new trajectories inside the tube, and the fraction inside at all steps."""
    x0 = jnp.asarray(system.center0) + config.radius * sample_sphere(key, FRESH, system.state_dim)
    ys = jax.jit(jax.vmap(system.trajectory))(x0)  # (FRESH, T, m)
    steps = jnp.arange(system.horizon)
    ratios = jax.vmap(lambda y: jax.vmap(lambda t, yt: ratio(tube, t, yt))(steps, y))(ys)
    inside = np.asarray(ratios <= 1.0)
    return inside.mean(axis=0), inside.all(axis=1).mean()


def check_coverage(system, config, seed=0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CoverageWarning)  # coverage is measured below either way
        tube, report = compute_tube(system, config, key=jax.random.PRNGKey(seed))
    per_step, whole = inside_fraction(system, tube, config, jax.random.PRNGKey(seed + 1000))
    tolerance = 3 * math.sqrt(config.gamma * (1 - config.gamma) / FRESH)
    worst = int(per_step.argmin())
    assert per_step.min() >= 1 - config.gamma - tolerance, f"step {worst}: {per_step[worst]:.3f} inside"
    return report, per_step, whole


def test_van_der_pol_tube_covers():
    config = GoTubeConfig(gamma=0.1, mu=1.1, radius=0.01, batch_size=256)
    report, _, whole = check_coverage(van_der_pol(duration=2.0, dt=0.01), config)
    assert report.converged
    assert whole >= 0.9  # measured, not implied by the per-step bound


def test_nav2d_tube_covers():
    system = expert_closed_loop(load_shipped_expert("nav2d"), horizon=200)
    check_coverage(system, GoTubeConfig(bound="order", batch_size=512, metric="pca"))


@pytest.mark.parametrize("bound", ["order", "lipschitz"])
def test_inverted_pendulum_tube_covers(bound):
    system = expert_closed_loop(load_shipped_expert("inverted_pendulum"), horizon=40)
    # The Lipschitz bound on this 4-D sphere needs ~10k samples; 256 keep the test short.
    config = GoTubeConfig(bound=bound, batch_size=128, max_samples=256, metric="pca")
    report, _, _ = check_coverage(system, config)
    assert np.isfinite(report.coverage).all() and report.coverage.min() > 0
