"""A compiled env behind Gymnasium's API (`host.compiled_env`): the host commands take a registered env's name
where they take a Gymnasium id; its resets are the compiled env's, a crash is `terminated`, the time limit
`truncated`; an id that is neither kind is refused naming both."""

import jax
import numpy as np
import pytest
from conftest import TOY_ID, assert_refused_in_one_line

from tubedagger.envs.registry import make_env
from tubedagger.host.callable_expert import load_expert_callable
from tubedagger.host.compiled_env import CompiledHostEnv, registered_env_name
from tubedagger.host.experts import shipped_expert
from tubedagger.host.spaces import env_sizes, make_gym_env, max_episode_steps, reward_threshold


def test_a_registered_name_is_the_compiled_env_stepped_from_the_host():
    env = make_gym_env("nav2d")
    assert isinstance(env, CompiledHostEnv) and env.registry_name == "nav2d"
    assert (max_episode_steps(env), reward_threshold(env)) == (200, 150.0)
    obs_size, box = env_sizes(env)
    assert obs_size == 4 and box.low.tolist() == [-1.0, -1.0] and box.high.tolist() == [1.0, 1.0]
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, np.asarray(make_env("nav2d").reset(jax.random.PRNGKey(3)).obs))
    # Straight left from the start (4, 0): into the wall at x = 1.75, a crash, so `terminated`.
    for t in range(200):
        obs, reward, terminated, truncated, _ = env.step(np.array([-1.0, 0.0], np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated and obs[0] > 1.0 and t < 60, (t, obs)
    # Standing still until the episode length: `truncated` at step 200.
    env.reset(seed=0)
    ends = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(200)]
    assert ends[-1] == (False, True) and not any(any(end) for end in ends[:-1])
    assert env._step._cache_size() == 1  # the reset's state and the step's alike: one compile of the step


def test_gymnasium_ids_stay_gymnasium_and_unknown_ids_name_both_kinds():
    assert registered_env_name("InvertedPendulum-v5") is None and registered_env_name(TOY_ID) is None
    assert registered_env_name("inverted_pendulum") == "inverted_pendulum"
    assert not isinstance(make_gym_env(TOY_ID), CompiledHostEnv)
    with pytest.raises(ValueError) as caught:
        make_gym_env("nav3d")
    message = str(caught.value)
    assert "'nav3d'" in message and "gymnasium.pprint_registry()" in message and "nav2d, inverted_pendulum" in message


def test_the_shipped_expert_drives_its_compiled_env_and_refuses_others():
    env = make_gym_env("inverted_pendulum")
    expert = load_expert_callable(shipped_expert, env)
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(100):
        obs, reward, terminated, truncated, _ = env.step(expert(obs))
        total += reward
        assert not terminated
    assert total == 100.0  # the pole stays up: reward 1 a step
    with pytest.raises(ValueError, match="has no shipped expert; allowed: .*nav2d, inverted_pendulum"):
        load_expert_callable(shipped_expert, make_gym_env(TOY_ID))


def test_host_run_refuses_an_unknown_env_in_one_line(tmp_path, capsys):
    from tubedagger.cli import main

    code = main(["host-run", "nav3d", str(tmp_path / "x"), "--expert", "tubedagger.host.experts:shipped_expert",
                 "--algorithms", "lazy"])
    out, err = capsys.readouterr()
    assert_refused_in_one_line(code, out, err, "env id 'nav3d' is neither a Gymnasium id")
    assert not (tmp_path / "x").exists()
