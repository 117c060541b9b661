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


NAV2D_HORIZON = 100
"""Steps of the recorded nav2d episodes: the shipped expert reaches the goal in about 90."""


def nav2d_tube(path, *, episodes=80, action_noise=0.1):
    """A recorded tube of the shipped nav2d expert with noise `action_noise` on the host env (what host-collect +
    host-tube make)."""
    from tubedagger.host.callable_expert import load_expert_callable
    from tubedagger.host.collect import collect_recordings
    from tubedagger.host.experts import shipped_expert
    from tubedagger.host.spaces import make_gym_env
    from tubedagger.tube.io import save_tube
    from tubedagger.tube.recorded import RecordedTubeConfig, recorded_tube

    env = make_gym_env("nav2d")
    expert = load_expert_callable(shipped_expert, env)
    rec = collect_recordings(env, expert, episodes=episodes, seed=1, horizon=NAV2D_HORIZON, action_noise=action_noise)
    tube, meta = recorded_tube(rec, RecordedTubeConfig())
    save_tube(tube, path, meta)
    return path


def assert_refused_in_one_line(code, out, err, words):
    """A refusal of the command line: exit 2, one 'tubedagger: error:' line that holds `words`, no traceback."""
    errors = [line for line in err.splitlines() if line.startswith("tubedagger: error:")]
    assert code == 2 and len(errors) == 1 and words in errors[0], err
    assert "Traceback" not in out + err
