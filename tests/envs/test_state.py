"""Physical state get/set: round trips through wrappers and masks, for nav2d and Brax."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.envs import make_env, nominal_state, physical_state, reset_to, state_size


@pytest.mark.parametrize("name", ["nav2d", "inverted_pendulum"])
def test_round_trip(name, key, request):
    env = request.getfixturevalue({"nav2d": "nav2d", "inverted_pendulum": "pendulum"}[name])
    state = env.reset(key)
    x = physical_state(env, state)
    assert x.shape == (state_size(env),)
    again = jax.jit(lambda x: reset_to(env, x))(x)
    np.testing.assert_allclose(physical_state(env, again), x, atol=1e-6)
    np.testing.assert_allclose(again.obs, state.obs, atol=1e-6)
    assert again.info["steps"] == 0  # the EpisodeWrapper counter restarts
    # Stepping from the set state equals stepping from the original one.
    action = jnp.full((env.action_size,), 0.3)
    np.testing.assert_allclose(env.step(again, action).obs, env.step(state, action).obs, atol=1e-5)


def test_set_state_is_vmappable_and_sets_what_it_is_given(pendulum):
    xs = nominal_state(pendulum) + jnp.array([[0.1, 0.02, 0.0, 0.0], [-0.1, 0.0, 0.3, -0.2]])
    states = jax.jit(jax.vmap(lambda x: reset_to(pendulum, x)))(xs)
    np.testing.assert_allclose(jax.vmap(lambda s: physical_state(pendulum, s))(states), xs, atol=1e-6)
    # inverted_pendulum observes (q, qd) directly.
    np.testing.assert_allclose(states.obs, xs, atol=1e-6)


def test_set_state_recomputes_masked_observations():
    env = make_env("nav2d", obs_mask="qd")
    state = reset_to(env, jnp.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_array_equal(state.obs, [3.0, 4.0])


def test_nominal_state_is_the_centre_of_the_reset_noise(nav2d, pendulum, key):
    for env in (nav2d, pendulum):
        xs = jax.vmap(lambda k: physical_state(env, env.reset(k)))(jax.random.split(key, 512))
        np.testing.assert_allclose(xs.mean(0), nominal_state(env), atol=0.01)


def test_wrong_state_shape_names_both(nav2d):
    with pytest.raises(ValueError, match=r"shape \(3,\); expected \(4,\)"):
        reset_to(nav2d, jnp.zeros(3))
