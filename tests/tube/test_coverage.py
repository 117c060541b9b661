"""Statistical checks that computed tubes hold what they claim, on fresh starts drawn from the claimed set.

Every check draws FRESH new initial states from the initial set the tube
claims (the env's reset distribution, the ball's interior, or the sphere)
with its own key (independent of the key the tube was built with), rolls
them out, and counts:

* joint tubes: the fraction of trajectories inside every slice at once;
* per-step tubes: the fraction inside each slice, at the worst step.

Either must be >= 1 - gamma - 3 standard errors of a binomial proportion at
1 - gamma (3 * sqrt(gamma (1 - gamma) / FRESH) = 0.038 for gamma 0.2 and
FRESH 1000): a tube whose true coverage were exactly 1 - gamma would fail a
check with probability ~0.1%. `test_the_check_fails_on_a_tube_too_small`
shows the check can fail: the same tube with its radii shrunk misses it.
"""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.experiments.expert_tube import expert_closed_loop, resolve_expert
from tubedagger.tube import ratio
from tubedagger.tube.gotube import CoverageWarning, GoTubeConfig, compute_tube, initial_trajectories
from tubedagger.tube.systems import van_der_pol

FRESH = 1000


_FLAGS = {}
"""(id(system), kind, radius, num) -> (system, the compiled measurement): one program per system and initial
set, the tube its argument, so that tubes of one shape (two configs, a tube and its shrunk copy) share it."""


def inside(system, tube, kind, radius, key, num=FRESH):
    """(num, T) bool: fresh trajectories from the initial set `kind` inside each slice."""
    program = (id(system), kind, radius, num)
    if program not in _FLAGS:
        steps = jnp.arange(system.horizon)

        @jax.jit
        def flags(tube, k):
            ys = initial_trajectories(system, kind, radius, k, num)
            return jax.vmap(lambda y: jax.vmap(lambda t, yt: ratio(tube, t, yt))(steps, y))(ys) <= 1.0

        _FLAGS[program] = (system, flags)  # the system is kept: its id is not reused while the entry lives
    return np.asarray(_FLAGS[program][1](tube, key))


def tolerance(gamma, num=FRESH):
    return 3 * math.sqrt(gamma * (1 - gamma) / num)


def build(system, config, seed=0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CoverageWarning)  # coverage is measured below either way
        return compute_tube(system, config, key=jax.random.PRNGKey(seed))


def check(system, config, *, seed=0, tube=None):
    """Build (or take) the tube, then measure it on fresh starts; return (tube, report, fraction measured)."""
    report = None
    if tube is None:
        tube, report = build(system, config, seed)
    kind = config.initial_set_for(system)
    flags = inside(system, tube, kind, config.radius, jax.random.PRNGKey(seed + 1000))
    if config.statement == "joint":
        measured = float(flags.all(axis=1).mean())
    else:
        measured = float(flags.mean(axis=0).min())
    return tube, report, measured


def assert_covers(measured, config):
    assert measured >= 1 - config.gamma - tolerance(config.gamma), (
        f"{config.statement} coverage {measured:.3f} < 1 - gamma - tolerance = "
        f"{1 - config.gamma - tolerance(config.gamma):.3f}")


@pytest.fixture(scope="module")
def nav2d_system():
    return expert_closed_loop(resolve_expert("nav2d", None), horizon=200)


@pytest.fixture(scope="module")
def nav2d_reset_tube(nav2d_system):
    """The defaults' tube (reset starts, joint, order bound, batch 512) with its report: built once, measured
    as built and shrunk."""
    return build(nav2d_system, GoTubeConfig())


def test_nav2d_joint_tube_from_resets_covers_fresh_resets(nav2d_system, nav2d_reset_tube):
    config = GoTubeConfig()  # the defaults: reset starts, joint, order bound, batch 512
    tube, report = nav2d_reset_tube
    _, _, measured = check(nav2d_system, config, tube=tube)
    assert report.initial_set == "reset" and report.statement == "joint" and report.converged
    assert_covers(measured, config)


def test_nav2d_joint_tube_from_the_ball_covers_its_interior(nav2d_system):
    config = GoTubeConfig(initial_set="ball", radius=0.1)
    _, report, measured = check(nav2d_system, config, seed=3)
    assert report.initial_set == "ball"
    assert_covers(measured, config)


def test_the_check_fails_on_a_tube_too_small(nav2d_system, nav2d_reset_tube):
    """The same measurement on the tube with radii at 40%: most fresh trajectories leave it, and the check says so."""
    config = GoTubeConfig()
    tube, _ = nav2d_reset_tube
    _, _, measured = check(nav2d_system, config, tube=tube.replace(radius=0.4 * tube.radius))
    with pytest.raises(AssertionError, match="joint coverage"):
        assert_covers(measured, config)


def test_inverted_pendulum_short_joint_tube_covers_fresh_resets():
    system = expert_closed_loop(resolve_expert("inverted_pendulum", None), horizon=40)
    config = GoTubeConfig(batch_size=256)
    _, report, measured = check(system, config)
    assert report.initial_set == "reset" and report.converged
    assert_covers(measured, config)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["reset", "ball"])
def test_inverted_pendulum_1000_steps_joint_tube_covers(kind):
    """The issue's case: over 1000 steps, trajectories from the ball's interior left the sphere tube."""
    system = expert_closed_loop(resolve_expert("inverted_pendulum", None), horizon=1000)
    config = GoTubeConfig(initial_set=kind)
    _, report, measured = check(system, config)
    assert report.converged
    assert_covers(measured, config)


@pytest.fixture(scope="module")
def vdp():
    return van_der_pol(duration=2.0, dt=0.01)


@pytest.mark.parametrize("settings", [
    dict(bound="lipschitz", statement="per-step", initial_set="sphere"),  # GoTube's own setting
    dict(initial_set="sphere"),  # joint, order
    dict(initial_set="ball"),  # joint, order, from the interior
], ids=["lipschitz-per-step-sphere", "order-joint-sphere", "order-joint-ball"])
def test_van_der_pol_tube_covers(vdp, settings):
    config = GoTubeConfig(gamma=0.1, mu=1.1, radius=0.01, batch_size=256, **settings)
    _, report, measured = check(vdp, config)
    assert report.converged
    assert_covers(measured, config)
