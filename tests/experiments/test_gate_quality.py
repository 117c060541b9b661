"""A tube gate's operating point (`experiments.gate_quality`): both rates move the way a tube's size says."""

import warnings

import pytest

from tubedagger.experiments.expert_tube import build_tube, resolve_expert
from tubedagger.experiments.gate_quality import GateQualitySettings, gate_quality
from tubedagger.tube.config import GoTubeConfig

SETTINGS = GateQualitySettings(episodes=16, train_steps=50)


@pytest.fixture(scope="module")
def built():
    resolved = resolve_expert("nav2d")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tube, _, meta = build_tube(resolved, GoTubeConfig(batch_size=64), horizon=40, action_noise=0.1)  # nav2d: compiles fast
    return resolved, tube, meta


def test_a_huge_tube_misses_every_failure_and_a_tiny_one_alarms_on_the_expert(built):
    """Scaling one tube's radii: far out, nothing alarms (every failure missed); far in, everything does."""
    resolved, tube, meta = built
    huge = gate_quality(tube.replace(radius=tube.radius * 1e4), meta, resolved, SETTINGS).summary()
    tiny = gate_quality(tube.replace(radius=tube.radius * 1e-4), meta, resolved, SETTINGS).summary()
    assert huge["gate/bad_novice_episodes"] > 0  # an untrained novice does not get near the goal
    assert huge["gate/false_alarm"] == 0.0 and huge["gate/missed_failure"] == 1.0
    assert huge["gate/missed_failure_count"] == huge["gate/bad_novice_count"] > 0  # every failure missed: counted
    assert tiny["gate/false_alarm_count"] == tiny["gate/noisy_episodes"] == SETTINGS.episodes
    assert tiny["gate/false_alarm"] == 1.0 and tiny["gate/missed_failure"] == 0.0
    assert huge["gate/expert_calls"] == (16 + 2) * 40


def test_noisy_ratios_of_a_diagnose_give_the_same_rates_without_rolling_the_expert_again(built):
    """The demo passes `diagnose`'s noisy episodes (same σ, seed and count): the same operating point, and
    only the demonstrations' expert calls are new."""
    from tubedagger.experiments.tube_diagnosis import DiagnoseSettings, diagnose

    resolved, tube, meta = built
    own = gate_quality(tube, meta, resolved, SETTINGS).summary()
    ratios = diagnose(tube, meta, resolved, DiagnoseSettings(resets=1, episodes=16, sigma=SETTINGS.sigma,
                                                             beta_plus=SETTINGS.beta_plus, beta_minus=0.0)).episode_ratios
    given = gate_quality(tube, meta, resolved, SETTINGS, noisy_ratios=ratios).summary()
    assert {k: v for k, v in given.items() if k != "gate/expert_calls"} == pytest.approx(
        {k: v for k, v in own.items() if k != "gate/expert_calls"}, nan_ok=True)
    assert given["gate/expert_calls"] == 2 * 40
    with pytest.raises(ValueError, match=r"noisy_ratios has shape \(40,\); allowed: \(episodes, T\)"):
        gate_quality(tube, meta, resolved, SETTINGS, noisy_ratios=ratios[0])


def test_bad_settings_name_the_value():
    with pytest.raises(ValueError, match=r"bad_fraction = 1.5; it must be in \(0, 1\]"):
        GateQualitySettings(bad_fraction=1.5)
