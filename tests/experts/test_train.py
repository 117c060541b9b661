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
