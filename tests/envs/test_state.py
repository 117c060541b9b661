"""Physical state get/set: round trips through wrappers and masks, for nav2d and Brax.

Brax's physics run jitted here: eager, every op of a reset or a step compiles on its own (seconds each).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.envs import make_env, nominal_state, physical_state, reset_to, state_size


@pytest.mark.parametrize("name", ["nav2d", "inverted_pendulum"])
def test_round_trip(name, key, request):
    env = request.getfixturevalue({"nav2d": "nav2d", "inverted_pendulum": "pendulum"}[name])
    state = jax.jit(env.reset)(key)
    physical = jax.jit(lambda s: physical_state(env, s))
    x = physical(state)
    assert x.shape == (state_size(env),)
    again = jax.jit(lambda x: reset_to(env, x))(x)
    np.testing.assert_allclose(physical(again), x, atol=1e-6)
    np.testing.assert_allclose(again.obs, state.obs, atol=1e-6)
    assert again.info["steps"] == 0  # the EpisodeWrapper counter restarts
    # Stepping from the set state equals stepping from the original one (one compiled step for both).
    action = jnp.full((env.action_size,), 0.3)
    step = jax.jit(env.step)
    np.testing.assert_allclose(step(again, action).obs, step(state, action).obs, atol=1e-5)


def test_set_state_is_vmappable_and_sets_what_it_is_given(pendulum):
    xs = nominal_state(pendulum) + jnp.array([[0.1, 0.02, 0.0, 0.0], [-0.1, 0.0, 0.3, -0.2]])
    states = jax.jit(jax.vmap(lambda x: reset_to(pendulum, x)))(xs)
    np.testing.assert_allclose(jax.jit(jax.vmap(lambda s: physical_state(pendulum, s)))(states), xs, atol=1e-6)
    # inverted_pendulum observes (q, qd) directly.
    np.testing.assert_allclose(states.obs, xs, atol=1e-6)


def test_set_state_recomputes_masked_observations():
    env = make_env("nav2d", obs_mask="qd")
    state = jax.jit(lambda x: reset_to(env, x))(jnp.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_array_equal(state.obs, [3.0, 4.0])


def test_nominal_state_is_the_centre_of_the_reset_noise(nav2d, pendulum, key):
    for env in (nav2d, pendulum):
        xs = jax.jit(jax.vmap(lambda k: physical_state(env, env.reset(k))))(jax.random.split(key, 512))
        np.testing.assert_allclose(xs.mean(0), nominal_state(env), atol=0.01)


def test_wrong_state_shape_names_both(nav2d):
    with pytest.raises(ValueError, match=r"shape \(3,\); expected \(4,\)"):
        reset_to(nav2d, jnp.zeros(3))


# --- the env protocol -----------------------------------------------------------

from brax.envs.base import Env, State  # noqa: E402

from tubedagger.envs.protocol import BraxPipelineEnv, failure, physical_env  # noqa: E402


class Point(Env):
    """A user's env that is no Brax PipelineEnv: a 1-D point x' = x + a, implementing the protocol."""

    observation_size = 2
    action_size = 1
    backend = "point"

    def reset(self, rng):
        return self.reset_to(jnp.array([jax.random.uniform(rng), 0.0]), rng)

    def step(self, state, action):
        x = state.pipeline_state + jnp.array([action[0], 0.0])
        done = (x[0] > 1.0).astype(jnp.float32)
        return state.replace(pipeline_state=x, obs=x, done=done, metrics={"goal": done})

    def state_sizes(self):
        return 1, 1

    def physical_parts(self, pipeline_state):
        return pipeline_state[:1], pipeline_state[1:]

    def nominal_state(self):
        return jnp.array([0.5, 0.0])

    def reset_to(self, x, key=None):
        zero = jnp.zeros(())
        return State(pipeline_state=x, obs=x, reward=zero, done=zero, metrics={"goal": zero}, info={})

    def success(self, state):
        return state.metrics["goal"]


def test_a_user_env_implementing_the_protocol_gets_states_and_outcomes():
    point = Point()
    assert physical_env(point) is point and state_size(point) == 2
    state = reset_to(point, jnp.array([0.2, 0.0]))
    np.testing.assert_allclose(physical_state(point, state), [0.2, 0.0], rtol=1e-6)
    reached = point.step(state, jnp.array([1.0]))
    assert float(reached.done) == 1.0 and float(failure(point, reached)) == 0.0  # a success, not a failure


def test_an_env_without_the_protocol_is_refused_with_the_methods_to_write():
    class Bare(Env):
        observation_size, action_size, backend = 1, 1, "bare"

        def reset(self, rng):
            raise NotImplementedError

        def step(self, state, action):
            raise NotImplementedError

    with pytest.raises(TypeError, match=r"Bare has no physical state.*state_sizes, physical_parts, nominal_state"):
        state_size(Bare())


def test_nav2d_crash_is_a_failure_and_the_goal_is_not(nav2d):
    @jax.jit
    def done_and_failed(x):  # one step with no action from the physical state x
        state = nav2d.step(reset_to(nav2d, x), jnp.zeros(2))
        return state.done, failure(nav2d, state)

    done, failed = done_and_failed(jnp.array([1.80, 0.0, -3.0, 0.0]))
    assert float(done) == 1.0 and float(failed) == 1.0
    gx, gy = nav2d.unwrapped.config.goal
    done, failed = done_and_failed(jnp.array([gx + 0.42, gy, -1.0, 0.0]))
    assert float(done) == 1.0 and float(failed) == 0.0


def test_free_joint_quaternions_are_normalised_on_ant():
    # ant's torso is a free joint: q[3:7] is its orientation quaternion.
    from brax import envs as brax_envs

    ant = BraxPipelineEnv(brax_envs.get_environment("ant", backend="generalized"))
    q = jnp.asarray(ant.env.sys.init_q).at[3:7].add(jnp.array([0.3, -0.2, 0.1, 0.4]))
    fixed = ant.normalise_quaternions(q)
    assert float(jnp.linalg.norm(fixed[3:7])) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(fixed[3:7], q[3:7] / jnp.linalg.norm(q[3:7]), rtol=1e-6)
    np.testing.assert_array_equal(fixed[:3], q[:3])
    np.testing.assert_array_equal(fixed[7:], q[7:])  # hinge joints untouched
    pendulum = BraxPipelineEnv(brax_envs.get_environment("inverted_pendulum", backend="generalized"))
    q = jnp.array([0.3, -0.2])
    np.testing.assert_array_equal(pendulum.normalise_quaternions(q), q)  # no free or ball joint
