"""nav2d: Env API conformance, hand-worked dynamics, walls, goal, potential, render."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.envs import Nav2D, Nav2DConfig, episode, make_env, random_policy
from tubedagger.envs.nav2d import segments_hit_boxes


def test_api_shapes_jit_and_vmap(nav2d, key):
    assert (nav2d.observation_size, nav2d.action_size) == (4, 2)
    state = jax.jit(nav2d.reset)(key)
    assert state.obs.shape == (4,) and state.reward.shape == () and state.done.shape == ()
    step = jax.jit(nav2d.step)
    nxt = step(state, jnp.zeros(2))
    assert nxt.obs.shape == (4,)
    batch = jax.jit(jax.vmap(nav2d.reset))(jax.random.split(key, 7))
    assert batch.obs.shape == (7, 4)
    nxt = jax.jit(jax.vmap(nav2d.step))(batch, jnp.zeros((7, 2)))
    assert nxt.obs.shape == (7, 4) and nxt.done.shape == (7,)


def test_same_key_same_trajectory(nav2d, key):
    run = jax.jit(lambda k: episode(nav2d, random_policy(2), k, 50))
    a, b = run(key), run(key)
    np.testing.assert_array_equal(a.obs, b.obs)
    c = run(jax.random.PRNGKey(1))
    assert not np.allclose(a.obs, c.obs)


def test_reset_noise_is_bounded_around_the_start(key):
    env = Nav2D()
    states = jax.vmap(env.reset)(jax.random.split(key, 256)).obs
    nominal = np.array([4.0, 0.0, 0.0, 0.0])
    assert np.all(np.abs(states - nominal) <= env.config.reset_noise + 1e-6)
    assert np.std(states, axis=0).min() > 0.01


def test_hand_worked_step():
    env = Nav2D()
    c = env.config
    state = env.reset_to(jnp.array([4.0, 0.0, 1.0, -2.0]))
    nxt = env.step(state, jnp.array([0.5, 2.0]))  # the second component clips to 1
    vx = 1.0 + c.dt * (c.max_accel * 0.5 - c.drag * 1.0)
    vy = -2.0 + c.dt * (c.max_accel * 1.0 - c.drag * -2.0)
    expected = [4.0 + c.dt * vx, 0.0 + c.dt * vy, vx, vy]
    np.testing.assert_allclose(nxt.obs, expected, rtol=1e-6)
    progress = env.potential(jnp.array([4.0, 0.0])) - env.potential(jnp.array(expected[:2]))
    np.testing.assert_allclose(nxt.reward, c.progress_scale * progress, rtol=1e-5)
    assert nxt.done == 0.0


def test_wall_contact_ends_the_episode_as_a_crash():
    env = Nav2D()
    # Just right of the first wall (x in [1.25, 1.75], y <= 0.75), flying left.
    state = env.reset_to(jnp.array([1.80, 0.0, -3.0, 0.0]))
    nxt = env.step(state, jnp.zeros(2))
    assert nxt.done == 1.0 and nxt.metrics["crashed"] == 1.0 and nxt.metrics["reached_goal"] == 0.0
    assert nxt.reward == pytest.approx(-env.config.crash_penalty)
    # A finished episode stays finished and gives nothing more.
    after = env.step(nxt, jnp.ones(2))
    assert after.done == 1.0 and after.reward == 0.0
    np.testing.assert_array_equal(after.obs, nxt.obs)


def test_leaving_the_arena_is_a_crash():
    env = Nav2D()
    nxt = env.step(env.reset_to(jnp.array([4.99, 0.0, 2.0, 0.0])), jnp.ones(2))
    assert nxt.done == 1.0 and nxt.metrics["crashed"] == 1.0


def test_goal_detection_gives_the_bonus():
    env = Nav2D()
    gx, gy = env.config.goal
    state = env.reset_to(jnp.array([gx + env.config.goal_radius + 0.02, gy, -1.0, 0.0]))
    nxt = env.step(state, jnp.zeros(2))
    assert nxt.done == 1.0 and nxt.metrics["reached_goal"] == 1.0 and nxt.metrics["crashed"] == 0.0
    assert nxt.reward > env.config.goal_bonus


def test_route_potential_is_the_shortest_wall_free_path():
    env = Nav2D()
    goal = jnp.array(env.config.goal)
    # In straight sight of the goal: the potential is the Euclidean distance.
    assert float(env.potential(jnp.array([-3.0, 0.0]))) == pytest.approx(1.0, abs=1e-5)
    # Behind both walls the path is longer than the straight line.
    start = jnp.array(env.config.start)
    assert float(env.potential(start)) > float(jnp.linalg.norm(start - goal)) + 1.0


def test_segments_hit_boxes_hand_cases():
    box = jnp.array([[0.0, 0.0, 1.0, 1.0]])
    p = jnp.array([[-1.0, 0.5], [-1.0, 2.0], [0.5, 0.5], [2.0, 0.5], [-1.0, -1.0]])
    q = jnp.array([[2.0, 0.5], [2.0, 2.0], [0.6, 0.6], [3.0, 0.5], [2.0, 2.0]])
    np.testing.assert_array_equal(segments_hit_boxes(p, q, box), [True, False, True, False, True])


def test_random_policy_mostly_crashes_and_never_solves(nav2d, key):
    trajs = jax.jit(jax.vmap(lambda k: episode(nav2d, random_policy(2), k, 200)))(jax.random.split(key, 64))
    returns = np.asarray(trajs.reward.sum(-1))
    assert returns.max() < 150.0


def test_render_writes_a_png(tmp_path, nav2d, key):
    trajs = jax.vmap(lambda k: episode(nav2d, random_policy(2), k, 50))(jax.random.split(key, 3))
    out = nav2d.unwrapped.render(list(np.asarray(trajs.obs)), str(tmp_path / "nav.png"))
    data = open(out, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    with pytest.raises(ValueError, match="expected \\(T, >=2\\)"):
        nav2d.unwrapped.render([np.zeros(5)], str(tmp_path / "bad.png"))
    assert not (tmp_path / "bad.png").exists()


@pytest.mark.parametrize("change, message", [
    ({"dt": 0.0}, r"Nav2DConfig.dt = 0.0; allowed: dt > 0"),
    ({"drag": -1.0}, r"Nav2DConfig.drag = -1.0; allowed: a finite number >= 0"),
    ({"arena": (1.0, 0.0, -1.0, 2.0)}, r"Nav2DConfig.arena = .*x_min < x_max"),
    ({"walls": ((0.0, 0.0, 0.0, 1.0),)}, r"Nav2DConfig.walls\[0\]"),
    ({"start": (1.5, 0.0)}, r"Nav2DConfig.start = \(1.5, 0.0\); allowed: a point .* outside every wall"),
    ({"goal": (9.0, 0.0)}, r"Nav2DConfig.goal = .* inside the arena"),
])
def test_config_is_validated(change, message):
    with pytest.raises(ValueError, match=message):
        Nav2DConfig(**change)
    with pytest.raises(ValueError, match="takes no keyword arguments"):
        Nav2D(walls=())


def test_config_defaults_and_overrides_are_accepted():
    assert make_env("nav2d", config=Nav2DConfig(goal_radius=1.0)).unwrapped.config.goal_radius == 1.0
