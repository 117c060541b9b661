"""`[tube] construction = "auto"` (`experiments.auto_tube`): the candidates are GoTube's own tubes, the chosen one
holds fresh noisy-expert episodes as its claim says, the rule picks as written, and a sweep runs it."""

import json
import warnings

import numpy as np
import pytest

from tubedagger.experiments.auto_tube import (AUTO_GAMMA, AUTO_PAIR, MISSED_TOLERANCE, AutoSettings, Candidate,
                                              Scored, apply_rule, choose_tube, table)
from tubedagger.experiments.config import TubeSettings
from tubedagger.experiments.expert_tube import resolve_expert

HORIZON = 40  # nav2d compiles fast; 40 steps are enough for novices to go wrong
SETTINGS = AutoSettings(noisy_episodes=128, novice_episodes=16, train_steps=50)
BASE = TubeSettings(batch_size=64)


@pytest.fixture(scope="module")
def chosen():
    resolved = resolve_expert("nav2d")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return resolved, choose_tube(resolved, horizon=HORIZON, sigma=0.1, base=BASE, settings=SETTINGS)


def test_a_candidate_is_gotubes_own_tube_from_the_same_rollouts(chosen):
    """The family's (obs, claim γ 0.2, μ 1) candidate, recalibration undone, is the tube `tube compute` builds for
    those settings with the same seed: the same starts, noise and keys, so the same centre, metric and radius."""
    from tubedagger.experiments.auto_tube import _candidate_tube, _columns, _family_rollouts
    from tubedagger.experiments.expert_tube import build_tube, closed_loop_env
    from tubedagger.tube.systems import EVERY_SPACE, env_closed_loop

    resolved, _ = chosen
    expert = resolved.expert
    system = env_closed_loop(closed_loop_env(resolved), expert.policy(deterministic=True), horizon=HORIZON,
                             space=EVERY_SPACE, env_name="nav2d", action_noise=0.1)
    probe, calibration, counted = _family_rollouts(system, BASE.batch_size, 0)
    columns = _columns(expert.obs_size, expert.action_size, probe.shape[-1])
    for space in ("obs", "obs+action"):
        candidate = Candidate(space=space, quantile="claim", gamma=0.2, mu=1.0)
        ours = _candidate_tube(candidate, BASE, probe, calibration, counted, columns[space],
                               np.arange(HORIZON, dtype=np.float32) * system.dt)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            theirs = build_tube(resolved, candidate.settings(BASE), space=space, horizon=HORIZON, action_noise=0.1)[0]
        assert ours.coordinates == theirs.coordinates
        np.testing.assert_allclose(ours.center, theirs.center, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ours.radius, theirs.radius, rtol=1e-3)


def test_the_chosen_tube_holds_fresh_noisy_expert_episodes_as_its_claim_says(chosen):
    """The claim: a fresh noisy-expert episode stays inside every slice with P >= 0.8. Episodes drawn with a seed
    no part of the choice used (its y_t as the recalibration's) cross ratio 1 in at most that share (binomial
    slack of 3 sigma), and some do: the boundary is the claim's order statistic, not a tube nothing reaches."""
    from tubedagger.experiments.auto_tube import _columns, _noisy_episodes, _peaks
    from tubedagger.experiments.expert_tube import closed_loop_env
    from tubedagger.tube.tube import SPACE_OF

    resolved, choice = chosen
    expert, episodes = resolved.expert, 512
    ys, alive = _noisy_episodes(closed_loop_env(resolved), expert.policy(deterministic=True), expert, HORIZON, 0.1,
                                seed=12345, episodes=episodes)
    columns = _columns(expert.obs_size, expert.action_size, ys.shape[-1])[SPACE_OF[choice.tube.coordinates]]
    crossed = float(np.mean(_peaks(choice.tube, ys[..., columns], alive) > 1.0))
    assert 0 < crossed <= AUTO_GAMMA + 3 * np.sqrt(AUTO_GAMMA * (1 - AUTO_GAMMA) / episodes)


def test_the_recalibration_puts_the_claims_order_statistic_at_ratio_one(chosen):
    """Every candidate's false alarms at β+ 1 are the share of the recalibration episodes above their k-th
    smallest peak: (E - k) / E, k the claim's rank, at most AUTO_GAMMA."""
    _, choice = chosen
    k, episodes = choice.recalibration_rank, SETTINGS.noisy_episodes
    for scored in choice.scored:
        assert scored.false_alarm == pytest.approx((episodes - k) / episodes, abs=1.5 / episodes)
        assert scored.false_alarm <= AUTO_GAMMA
    assert choice.metadata["order_rank"] == k and choice.metadata["converged"]
    assert choice.thresholds == AUTO_PAIR


def test_every_expert_call_is_counted_and_the_table_names_every_candidate(chosen):
    _, choice = chosen
    calls = choice.expert_calls
    assert calls["tube rollouts"] == 3 * BASE.batch_size * HORIZON
    assert calls["noisy episodes"] == SETTINGS.noisy_episodes * HORIZON
    assert calls["demonstrations"] == SETTINGS.demos * HORIZON
    assert calls["total"] == choice.metadata["expert_calls"] == sum(v for k, v in calls.items() if k != "total")
    rows = choice.rows()
    # nav2d's state is its observation: no state candidates; 3 radius rules x 2 mus per space
    assert {row["space"] for row in rows} == {"obs", "obs+action"} and len(rows) == 12
    assert sum(row["chosen"] for row in rows) == 1
    text = table(rows)
    assert text.count("**chosen**") == 1 and all(row["candidate"] in text for row in rows)
    json.dumps(choice.metadata)  # the tube file's metadata is JSON


def _scored(label, missed, alarm_time):
    return Scored(candidate=Candidate(space=label, quantile="claim", gamma=0.2, mu=1.0), raw_false_alarm=0.5,
                  raw_missed=0.0, scale=1.0, false_alarm=0.1, missed=missed, alarm_time=alarm_time,
                  mean_log_radius=0.0)


def test_the_rule_takes_the_fewest_missed_failures_then_the_earliest_alarm_then_the_first():
    within = MISSED_TOLERANCE / 2
    scored = [_scored("a", 0.0, 0.5), _scored("b", within, 0.2), _scored("c", 0.3, 0.0), _scored("d", within, 0.2)]
    chosen, why = apply_rule(scored)
    assert chosen == 1  # c alarms earliest but misses too many; b and d tie, b comes first
    assert "3 of 4 candidates" in why and "0.20" in why
    assert apply_rule([_scored("a", float("nan"), 0.4), _scored("b", float("nan"), 0.1)])[0] == 1
    assert apply_rule([_scored("a", float("nan"), 1.0), _scored("b", 0.5, 0.0)])[0] == 1  # NaN: none went bad


def test_a_sweep_with_construction_auto_runs_the_rules_tube_and_thresholds(tmp_path):
    from tubedagger.experiments import SweepConfig, run_sweep
    from tubedagger.experiments.report import write_report
    from tubedagger.experiments.store import ResultsStore
    from tubedagger.tube.io import load_tube

    config = SweepConfig(name="auto", env="nav2d", seeds=(0,), algorithms=("tube",),
                         tube=TubeSettings(construction="auto", batch_size=64, horizon=HORIZON),
                         loop={"iterations": 2, "episode_length": HORIZON, "train_steps": 50})
    assert config.tube_variants == ("auto",) and config.params["tube"] == {"beta_minus": 0.5, "beta_plus": 1.0}
    from tubedagger.experiments.sweep_plan import plan_lines

    planned = next(line for line in plan_lines(config) if line.startswith("tube auto"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_sweep(config, tmp_path / "run")
    rows = ResultsStore(tmp_path / "run").read()
    assert set(rows["variant"]) == {"auto"}
    assert set(rows["beta_minus"]) == {0.5} and set(rows["beta_plus"]) == {1.0}
    tube, meta = load_tube(tmp_path / "run" / "tubes" / "auto.npz")
    assert meta["construction"] == "auto" and meta["candidate"] in {r["candidate"] for r in meta["auto_table"]}
    assert float(rows["tube/expert_calls"].iloc[0]) == meta["expert_calls"]
    assert f"= {meta['expert_calls']:,} expert calls" in planned  # `sweep --plan` counted what it cost
    stamp = (tmp_path / "run" / "tubes" / "auto.npz").stat().st_mtime_ns
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_sweep(config, tmp_path / "run")  # resumes: the stored tube is verified against its record, not rebuilt
    assert (tmp_path / "run" / "tubes" / "auto.npz").stat().st_mtime_ns == stamp
    report = write_report(tmp_path / "run").read_text()
    assert "construction auto chose" in report and "**chosen**" in report


@pytest.mark.parametrize("table_, extra, words", [
    ({"construction": "bogus"}, {}, "tube.construction = 'bogus'; allowed: \"auto\""),
    ({"construction": "auto", "source": {"name": "recorded", "recordings": "x.npz"}}, {}, "cannot be given with it"),
    ({"construction": "auto"}, {"tube_variants": ["state"]}, "leave tube_variants out"),
    ({"construction": "auto"}, {"novice": "final", "certify": True}, "certify = true with tube.construction"),
    ({}, {"tube_variants": ["auto"]}, "unknown tube variant 'auto'"),
])
def test_bad_auto_settings_are_refused_in_one_line(table_, extra, words):
    from tubedagger.experiments.config import sweep_from_dict

    with pytest.raises(ValueError, match=None) as error:
        sweep_from_dict({"name": "x", "env": "nav2d", "algorithms": ["tube"], "tube": table_, **extra})
    assert words in str(error.value) and "\n" not in str(error.value)


def test_tube_compute_construction_auto_and_tube_diagnose_say_what_the_rule_chose(tmp_path, capsys):
    from tubedagger.cli import main
    from tubedagger.tube.io import load_tube

    out = tmp_path / "auto.npz"
    command = ["tube", "compute", "--env", "nav2d", "--horizon", str(HORIZON), "--batch-size", "64",
               "--construction", "auto", "--out", str(out)]
    assert main(command) == 0
    printed = capsys.readouterr().out
    meta = load_tube(out)[1]
    assert f"construction auto chose {meta['candidate']}" in printed and "**chosen**" in printed
    assert f"{meta['expert_calls']:,} expert calls" in printed
    assert main(["tube", "diagnose", str(out), "--episodes", "8", "--resets", "16"]) == 0
    assert f"construction auto chose {meta['candidate']}" in capsys.readouterr().out
    assert main(command) == 2  # an existing file: refused without --overwrite (bad input: exit 2)
    assert "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("extra, words", [
    (["--construction", "bogus"], "--construction 'bogus'; allowed: auto"),
    (["--construction", "auto", "--space", "state"], "chooses the tube's space itself"),
])
def test_tube_compute_refuses_bad_auto_options_in_one_line(tmp_path, capsys, extra, words):
    from tubedagger.cli import main

    assert main(["tube", "compute", "--env", "nav2d", "--out", str(tmp_path / "t.npz"), *extra]) == 2
    error = capsys.readouterr().err.strip()
    assert words in error and "\n" not in error
