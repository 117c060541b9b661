"""PPO training through `train_expert`, and the experts that ship with the package."""

import json

import jax
import numpy as np
import pytest

from tubedagger.envs import episode_returns, make_env, random_policy
from tubedagger.experts import SHIPPED_EXPERTS, evaluate_expert, load_shipped_expert, preset_for, train_expert


def test_short_ppo_on_nav2d_beats_random_by_a_clear_margin(tmp_path):
    preset = preset_for("nav2d", num_timesteps=1_000_000, num_evals=2)
    reports = []
    path, expert = train_expert("nav2d", tmp_path / "nav", preset=preset, seed=0,
                                progress_fn=lambda step, m: reports.append(step))
    env = make_env("nav2d")
    random_returns = np.asarray(jax.jit(lambda k: episode_returns(env, random_policy(2), k, 64, 200))(jax.random.PRNGKey(3)))
    trained = expert.metadata["eval_reward"]["mean"]
    # Random flight crashes (mean about -30); even a short run learns to fly
    # most of the route without crashing.
    assert trained > random_returns.mean() + 50.0, (trained, random_returns.mean())
    assert reports and reports[-1] >= 1_000_000
    meta = json.loads((path / "expert.json").read_text())["metadata"]
    for field in ("env", "obs_size", "action_size", "seed", "eval_reward", "train_seconds", "versions", "preset"):
        assert field in meta


def test_train_refuses_an_existing_directory_before_training(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(FileExistsError):
        train_expert("nav2d", tmp_path / "exists")


@pytest.mark.parametrize("name", SHIPPED_EXPERTS)
def test_shipped_experts_solve_their_env(name):
    expert = load_shipped_expert(name)
    returns = evaluate_expert(expert, episodes=8, seed=123)
    from tubedagger.envs import env_spec

    assert returns.min() >= env_spec(name).solved_reward, returns
    recorded = expert.metadata["eval_reward"]["mean"]
    assert abs(returns.mean() - recorded) <= 0.05 * abs(recorded) + 1.0


@pytest.mark.parametrize("overrides, match", [
    ({"num_timesteps": 0}, r"num_timesteps \(--timesteps\) = 0; allowed: an integer >= 1"),
    ({"num_timesteps": 1000}, r"num_timesteps \(--timesteps\) = 1000; allowed: at least one PPO update"),
    ({"num_envs": 0}, r"num_envs \(--num-envs\) = 0; allowed: an integer >= 1"),
    ({"num_envs": -3}, r"num_envs \(--num-envs\) = -3"),
    ({"num_envs": 3}, r"num_envs \(--num-envs\) = 3; allowed: a divisor of batch_size \* num_minibatches = 2048"),
    ({"num_envs": 256.0}, r"num_envs \(--num-envs\) = 256.0"),
    ({"learning_rate": float("nan")}, "learning_rate = nan; allowed: a number > 0"),
    ({"discounting": 1.5}, r"discounting = 1.5; allowed: a number in \(0, 1\]"),
    ({"normalize_observations": 1}, "normalize_observations = 1"),
    ({"wings": 2}, "unknown PPO preset fields"),
])
def test_bad_ppo_settings_are_refused_naming_the_value(overrides, match):
    with pytest.raises(ValueError, match=match):
        preset_for("nav2d", **overrides)


def test_every_shipped_preset_is_valid():
    from tubedagger.experts import PRESETS

    for name in PRESETS:
        assert preset_for(name).steps_per_update <= preset_for(name).num_timesteps


@pytest.mark.parametrize("kwargs, match", [
    ({"eval_episodes": 0}, r"eval_episodes \(--eval-episodes\) = 0; allowed: an integer >= 1"),
    ({"seed": -1}, "seed = -1; allowed: an integer >= 0"),
    ({"seed": 1.5}, "seed = 1.5"),
])
def test_train_refuses_bad_arguments_before_training(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        train_expert("nav2d", tmp_path / "out", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_train_refuses_a_missing_parent_before_training(tmp_path):
    from tubedagger.io_utils import MissingParentError

    with pytest.raises(MissingParentError, match=f"folder {tmp_path / 'typo'} does not exist"):
        train_expert("nav2d", tmp_path / "typo" / "out")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("episodes, match", [(0, "episodes = 0"), (-3, "episodes = -3"), (2.5, "episodes = 2.5")])
def test_evaluate_refuses_bad_episode_counts(episodes, match):
    with pytest.raises(ValueError, match=match + "; allowed: an integer >= 1"):
        evaluate_expert(load_shipped_expert("nav2d"), episodes=episodes)
