"""Fixtures of the host tests: the package's tiny point-mass env (tubedagger.host.toy) and a small loop config."""

import gymnasium
import pytest

from tubedagger.host.toy import ENV_ID, point_mass_expert  # noqa: F401  (registers PointMass-v0)

TOY_ID = f"tubedagger.host.toy:{ENV_ID}"


class CountingExpert:
    """The toy PD expert, counting its calls; raises once its call number reaches `fail_at` (None: never)."""

    def __init__(self, fail_at=None):
        self.calls, self.fail_at = 0, fail_at

    def __call__(self, obs):
        self.calls += 1
        if self.fail_at is not None and self.calls >= self.fail_at:
            raise RuntimeError(f"the operator let go of the joystick (call {self.calls})")
        return point_mass_expert(obs)


@pytest.fixture
def toy_env():
    return gymnasium.make(TOY_ID)


def small_config(**overrides):
    """A loop small enough to compile in seconds: few iterations, a tiny novice, short training."""
    from tubedagger.loop import LoopConfig

    values = dict(iterations=3, eval_episodes=2, expert_episodes=1, collect_episodes=1, train_steps=20,
                  batch_size=32, hidden_sizes=(16,), obs_normalizer="none", stop_after_solved=None,
                  solved_reward=29.0)
    values.update(overrides)
    return LoopConfig(**values)


def assert_refused_in_one_line(code, out, err, words):
    """A refusal of the command line: exit 2, one 'tubedagger: error:' line that holds `words`, no traceback."""
    errors = [line for line in err.splitlines() if line.startswith("tubedagger: error:")]
    assert code == 2 and len(errors) == 1 and words in errors[0], err
    assert "Traceback" not in out + err
