"""The full presets reach the solved reward (slow: run with `pytest -m slow`)."""

import pytest

from tubedagger.envs import env_spec
from tubedagger.experts import train_expert


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nav2d", "inverted_pendulum"])
def test_preset_reaches_the_solved_reward(name, tmp_path):
    _, expert = train_expert(name, tmp_path / name, seed=1)
    assert expert.metadata["eval_reward"]["mean"] >= env_spec(name).solved_reward
