"""Built-in closed-loop systems: dynamics, shapes and derivatives."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tubedagger.experts import load_shipped_expert
from tubedagger.tube.systems import (ClosedLoop, env_closed_loop, linear_closed_loop, nn_pendulum, ode_closed_loop,
                                     start_keys,
                                     van_der_pol)


def test_van_der_pol_matches_scipy():
    system = van_der_pol(duration=2.0, dt=0.01)
    assert system.horizon == 201 and system.state_dim == 2
    ys = np.asarray(jax.jit(system.trajectory)(jnp.asarray(system.center0)))
    reference = solve_ivp(lambda t, s: [s[1], (s[0] ** 2 - 1) * s[1] - s[0]], (0, 2), [-1.0, -1.0],
                          t_eval=system.times().astype(float), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ys, reference.y.T, atol=1e-4)


def test_ode_jacobian_matches_finite_differences():
    """The variational equations give dx(t)/dx0 at every step, and the same trajectory as the plain solve."""
    system = van_der_pol(duration=1.0, dt=0.05)
    x0 = jnp.asarray(system.center0)
    ys, jac = jax.jit(system.trajectory_and_jacobian)(x0)  # (T, m), (T, m, n)
    # One compiled solve for the five trajectories: eager, each call would compile the solve again (diffrax
    # jits it per vector field, and `trajectory` makes a new one per call).
    trajectory = jax.jit(system.trajectory)
    np.testing.assert_allclose(np.asarray(ys), np.asarray(trajectory(x0)), atol=1e-5)
    eps = 1e-3
    columns = [(trajectory(x0 + eps * e) - trajectory(x0 - eps * e)) / (2 * eps) for e in jnp.eye(2)]
    np.testing.assert_allclose(np.asarray(jac), np.stack(columns, axis=-1), rtol=2e-2, atol=1e-3)
    assert system.flow and system.initial_sets == ("sphere", "ball")


def test_ode_starts_roll_out_one_after_another_on_a_cpu_with_the_vmapped_numbers():
    """`sequential` (lax.map) is a choice of speed: each start gives the trajectory the vmapped batch gives it,
    to the solver's tolerance (the compiled programs round differently, so not bit for bit)."""
    from tubedagger.tube.gotube import GoTubeConfig, compute_tube, initial_trajectories

    system = van_der_pol(duration=2.0, dt=0.05)
    assert system.sequential == (jax.default_backend() == "cpu")
    assert not ode_closed_loop(lambda x: -x, [1.0, 0.0], horizon=3, dt=0.1, name="decay", sequential=False).sequential
    one_by_one, vmapped = dataclasses.replace(system, sequential=True), dataclasses.replace(system, sequential=False)
    key = jax.random.PRNGKey(3)
    ys = [np.asarray(jax.jit(lambda k, s=s: initial_trajectories(s, "ball", 0.1, k, 8))(key)) for s in (one_by_one,
                                                                                                         vmapped)]
    assert ys[0].shape == ys[1].shape == (8, system.horizon, 2)
    # The controller holds each step's error to rtol 1e-6 of a state of size ~1; programs that round differently
    # take other steps, so over the 40 steps the two agree to ~1e-5 of that scale, not to the last bit.
    np.testing.assert_allclose(ys[0], ys[1], rtol=1e-5, atol=1e-5)
    # Both bounds evaluate through map_starts; the tubes agree to the solver's tolerance.
    for bound in ("order", "lipschitz"):
        config = GoTubeConfig(radius=0.01, batch_size=16, bound=bound, statement="per-step", initial_set="sphere")
        tubes = [compute_tube(s, config, key=key)[0] for s in (one_by_one, vmapped)]
        np.testing.assert_allclose(np.asarray(tubes[0].radius), np.asarray(tubes[1].radius), rtol=1e-3)
        np.testing.assert_allclose(np.asarray(tubes[0].center), np.asarray(tubes[1].center), atol=1e-5)


def test_map_starts_takes_tuples_of_rows():
    system = linear_closed_loop(np.eye(2), [0.0, 0.0], horizon=2)
    for sequential in (True, False):
        loop = dataclasses.replace(system, sequential=sequential)
        out = loop.map_starts(lambda a, b: a * b, (jnp.arange(3.0), jnp.arange(3.0) + 1))
        np.testing.assert_array_equal(np.asarray(out), [0.0, 2.0, 6.0])


def test_nn_pendulum_controller_stabilises_upright():
    system = nn_pendulum(duration=3.0, dt=0.05)
    ys = np.asarray(system.trajectory(jnp.asarray(system.center0)))
    assert ys[0, 0] == pytest.approx(0.5)
    assert np.abs(ys[-1]).max() < 0.05  # from 0.5 rad to upright within 3 s
    assert np.abs(ys[:, 0]).max() < 0.6
    # Without the controller the pendulum falls: the controller does the work.
    from tubedagger.tube.systems import _DAMPING, _GRAVITY

    def free(state):
        return jnp.stack([state[1], _GRAVITY * jnp.sin(state[0]) - _DAMPING * state[1]])

    falling = ode_closed_loop(free, [0.5, 0.0], horizon=60, dt=0.05, name="free pendulum")
    falling = np.asarray(falling.trajectory(jnp.array([0.5, 0.0])))
    assert np.abs(falling[:, 0]).max() > 1.5  # past 1.5 rad from upright within 3 s


def test_linear_system_steps():
    matrix = np.array([[0.0, 1.0], [-1.0, 0.0]])
    ys = np.asarray(linear_closed_loop(matrix, [1.0, 0.0], horizon=3).trajectory(jnp.asarray([1.0, 0.0])))
    np.testing.assert_allclose(ys, [[1, 0], [0, -1], [-1, 0]], atol=1e-6)


def test_env_system_outputs_observations_and_actions(nav2d):
    expert = load_shipped_expert("nav2d")
    plain = env_closed_loop(nav2d, expert.policy(), horizon=7, env_name="nav2d")
    with_action = env_closed_loop(nav2d, expert.policy(), horizon=7, with_action=True, env_name="nav2d")
    assert (plain.state_dim, plain.output_dim, with_action.output_dim) == (4, 4, 6)
    ys = np.asarray(jax.jit(with_action.trajectory)(jnp.asarray(plain.center0)))
    np.testing.assert_allclose(ys[0, :4], plain.center0, atol=1e-6)  # nav2d observes its state
    obs = jnp.asarray(ys[3, :4])
    np.testing.assert_allclose(ys[3, 4:], jax.jit(expert.policy())(obs, jax.random.PRNGKey(0)), atol=1e-5)


def test_env_system_rolls_out_from_the_env_reset(nav2d):
    """Reset starts are the env's own reset states (nominal +- 0.05 uniform on nav2d), or c0 when asked."""
    system = env_closed_loop(nav2d, lambda obs, key: jnp.zeros(2), horizon=3, env_name="nav2d")
    assert system.initial_sets == ("sphere", "ball", "reset") and not system.flow
    keys = jax.random.split(jax.random.PRNGKey(5), 4000)
    ys = np.asarray(jax.jit(jax.vmap(system.reset_trajectory, in_axes=(0, None)))(keys, False))
    np.testing.assert_allclose(ys[7, 0], np.asarray(jax.jit(nav2d.reset)(start_keys(keys[7])[0]).obs), atol=1e-6)
    offsets = ys[:, 0] - system.center0
    assert np.abs(offsets).max() <= 0.05 + 1e-6 and np.abs(offsets).max() > 0.049
    # Uniform on [-0.05, 0.05] per entry: variance 0.05^2 / 3, within 5 standard errors.
    np.testing.assert_allclose(offsets.var(axis=0), 0.05**2 / 3, rtol=5 * math.sqrt(0.8 / 4000))
    nominal = np.asarray(jax.jit(system.reset_trajectory)(keys[7], True))
    np.testing.assert_allclose(nominal, np.asarray(jax.jit(system.trajectory)(jnp.asarray(system.center0))), atol=1e-6)


def test_ant_reset_starts_are_the_env_reset_not_a_reconstruction():
    """Brax's ant reset leaves its quaternion unnormalised; the reset rollout keeps that state exactly."""
    from tubedagger.envs import make_env

    env = make_env("ant", episode_length=None)
    system = env_closed_loop(env, lambda obs, key: jnp.zeros(env.action_size), horizon=1, env_name="ant")
    key = jax.random.PRNGKey(3)

    @jax.jit  # one program (ant compiles slowly): the rollout's first output beside the env's own reset
    def first_and_reset(key):
        return system.reset_trajectory(key, False)[0], env.reset(start_keys(key)[0]).obs

    first, reset_obs = first_and_reset(key)
    np.testing.assert_allclose(np.asarray(first), np.asarray(reset_obs), atol=1e-6)


def test_bad_systems_are_rejected():
    with pytest.raises(ValueError, match="n >= 2"):
        ClosedLoop(name="x", center0=np.zeros(1), horizon=3, dt=0.1, trajectory=lambda x: x, coordinates="state")
    with pytest.raises(ValueError, match="horizon"):
        ClosedLoop(name="x", center0=np.zeros(2), horizon=0, dt=0.1, trajectory=lambda x: x, coordinates="state")


def test_env_system_holds_the_state_after_an_early_termination(pendulum):
    """Full push: the pendulum falls, the episode ends, and later outputs repeat the last state (no NaN)."""
    system = env_closed_loop(pendulum, lambda obs, key: jnp.ones(1), horizon=120, env_name="inverted_pendulum")
    ys = np.asarray(jax.jit(system.trajectory)(jnp.asarray(system.center0)))
    moving = np.abs(np.diff(ys, axis=0)).max(axis=1) > 0
    assert moving[0] and not moving[-1], "expected the pendulum to fall inside 120 steps"
    ended = int(np.argmin(moving))
    assert np.isfinite(ys).all() and not moving[ended:].any()
    np.testing.assert_array_equal(ys[ended + 1:], np.broadcast_to(ys[ended], ys[ended + 1:].shape))
