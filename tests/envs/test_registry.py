"""make_env, the names and solved thresholds, Brax conformance on inverted_pendulum, masks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.envs import ENV_NAMES, env_spec, episode, is_solved, make_env, random_policy


def test_unknown_env_lists_the_valid_names():
    with pytest.raises(ValueError, match="unknown environment 'antt'.*inverted_pendulum.*nav2d|nav2d.*inverted_pendulum"):
        make_env("antt")


def test_paper_envs_are_registered_with_the_papers_solved_rewards():
    paper = {"ant": 7000, "halfcheetah": 8000, "hopper": 2500, "inverted_pendulum": 1000, "inverted_double_pendulum": 5000}
    for name, reward in paper.items():
        assert env_spec(name).solved_reward == reward and env_spec(name).solved_source == "paper"
    for name in ["reacher", "pusher", "walker2d", "humanoid", "humanoidstandup", "nav2d"]:
        assert name in ENV_NAMES
    assert is_solved("inverted_pendulum", 1000.0) and not is_solved("inverted_pendulum", float("nan"))


def test_bad_backend_and_episode_length():
    with pytest.raises(ValueError, match="backend"):
        make_env("inverted_pendulum", backend="warp")
    with pytest.raises(ValueError, match="nav2d has its own dynamics"):
        make_env("nav2d", backend="generalized")
    with pytest.raises(ValueError, match="episode_length"):
        make_env("nav2d", episode_length=0)


def test_pendulum_conformance(pendulum, key):
    # Not pendulum.observation_size: Brax computes it by running reset eagerly (~10 s on a CPU); the episode's
    # observations give the size.
    assert pendulum.action_size == 1 and pendulum.unwrapped.backend == "generalized"
    # One compiled program (a Brax episode compiles for ~15 s on a CPU): vmapped over keys, called twice.
    run = jax.jit(jax.vmap(lambda k: episode(pendulum, random_policy(1), k, 30)))
    keys = jnp.stack([key, key, jax.random.PRNGKey(1)])
    a, b = run(keys), run(keys)
    assert a.obs.shape == (3, 30, 4)
    np.testing.assert_array_equal(a.obs, b.obs)  # the same key gives the same episode, call after call ...
    np.testing.assert_array_equal(a.obs[0], a.obs[1])  # ... and within a batch
    assert not np.array_equal(a.obs[0], a.obs[2])  # another key, another episode
    np.testing.assert_array_equal(a.final_done, [1.0, 1.0, 1.0])  # a random policy drops the pole within 30 steps


def test_episode_wrapper_truncates(key):
    env = make_env("nav2d", episode_length=5)
    traj = episode(env, lambda obs, k: jnp.zeros(2), key, 8)
    np.testing.assert_array_equal(traj.alive, [1, 1, 1, 1, 1, 0, 0, 0])


@pytest.mark.parametrize(
    "mask, expected",
    [("q", [0, 1]), ("qd", [2, 3]), ("q+qd", [0, 1, 2, 3]), ("first_half", [0, 1]),
     ("second_half", [2, 3]), ("odd", [1, 3]), ("even", [0, 2]), ("3,0", [3, 0])],
)
def test_masks_on_nav2d(mask, expected, key):
    full, masked = make_env("nav2d"), make_env("nav2d", obs_mask=mask)
    assert masked.observation_size == len(expected)
    s_full, s_masked = full.reset(key), masked.reset(key)
    np.testing.assert_array_equal(s_masked.obs, s_full.obs[jnp.array(expected)])
    a = jnp.array([0.3, -0.2])
    np.testing.assert_array_equal(masked.step(s_masked, a).obs, full.step(s_full, a).obs[jnp.array(expected)])


def test_state_masks_on_pendulum(key):
    env = make_env("inverted_pendulum", obs_mask="q")
    state = env.reset(key)
    np.testing.assert_array_equal(state.obs, state.pipeline_state.q)
    assert env.observation_size == 2


@pytest.mark.parametrize("mask", ["nope", "1,1", "0,9", ""])
def test_bad_masks_name_the_value(mask):
    with pytest.raises(ValueError, match="mask"):
        make_env("nav2d", obs_mask=mask)


def _check_facts(name, env):
    from tubedagger.envs.registry import derived_facts

    spec, facts = env_spec(name), derived_facts(env)  # what register_env measures on a user's env
    assert (spec.obs_size, spec.action_size, spec.state_size) == (
        facts["obs_size"], facts["action_size"], facts["state_size"]), name
    assert spec.dt == pytest.approx(facts["dt"], rel=1e-6), name  # Brax's dt is a float32 product


def test_static_facts_match_the_built_envs(nav2d, pendulum):
    # `tubedagger envs` prints these without building anything.
    _check_facts("nav2d", nav2d)
    _check_facts("inverted_pendulum", pendulum)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in ENV_NAMES if n not in ("nav2d", "inverted_pendulum")])
def test_static_facts_match_every_built_env(name):
    _check_facts(name, make_env(name, episode_length=None))


def test_observation_size_from_a_trace_is_brax_s():
    from tubedagger.envs.state import observation_size

    for env in (make_env("nav2d"), make_env("nav2d", obs_mask="odd"), make_env("nav2d", obs_mask="3,0,1")):
        assert observation_size(env) == env.observation_size
