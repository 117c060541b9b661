"""Any JAX policy as the compiled loop's expert (`experts.policy_expert`): named 'module:attr' wherever a
checkpoint is, it drives sweeps, tubes and the loop, is identified for tube reuse, and is refused clearly."""

import dataclasses

import jax
import pytest

from tubedagger.experiments.config import SweepConfig, TubeSettings
from tubedagger.experiments.expert_tube import resolve_expert
from tubedagger.experiments.sweep import load_results, run_sweep
from tubedagger.experts import PolicyExpert
from tubedagger.loop import LoopConfig, get_algorithm, make_run

LOOP = {"iterations": 1, "eval_episodes": 1, "train_steps": 10, "expert_episodes": 1, "episode_length": 40}


def test_a_policy_expert_is_resolved_and_identified_like_a_checkpoint():
    resolved = resolve_expert("nav2d", "pd_policy:NAV2D_PD")
    assert isinstance(resolved.expert, PolicyExpert) and resolved.env_name == "nav2d"
    assert resolve_expert("nav2d", "pd_policy:NAV2D_PD").sha256 == resolved.sha256  # stable: tubes are reused
    factory = resolve_expert("nav2d", "pd_policy:make_nav2d_pd")
    assert factory.expert.obs_size == 4 and factory.sha256 != resolved.sha256  # another identity, another digest
    action = resolved.expert.policy(deterministic=True)(jax.numpy.zeros(4), jax.random.PRNGKey(0))
    assert action.shape == (2,) and float(abs(action).max()) <= 1.0


@pytest.mark.parametrize("name, message", [
    ("pd_policy:PENDULUM_SIZED", "has obs_size 4 and action_size 1, but the env has obs_size 4 and action_size 2"),
    ("pd_policy:NOT_AN_EXPERT", "is of type 'int'; allowed: a PolicyExpert or a factory"),
    ("pd_policy:MISSING", "cannot be imported"),
    ("no_such_module_q:EXPERT", "cannot be imported"),
    ("pd_policy:NOT_FINITE", r"returned a non-finite action \[nan, nan\] at the reset state of env 'nav2d'"),
    ("pd_policy:ENV_UNITS", r"returned action\[0\] = 3 at the reset state .* outside the loop's \[-1, 1\]"),
    ("pd_policy:WRONG_SHAPE", r"returned an action of shape \(3,\) .*; allowed: shape \(2,\)"),
    ("pd_policy:NOT_JITTABLE", "cannot be run under jax.jit and jax.vmap"),
])
def test_a_bad_policy_expert_is_refused_naming_it(name, message):
    with pytest.raises(ValueError, match=message):
        resolve_expert("nav2d", name)
    with pytest.raises(ValueError, match="is for env 'nav2d', not 'inverted_pendulum'"):
        resolve_expert("inverted_pendulum", "pd_policy:NAV2D_PD")
    with pytest.raises(ValueError, match="identity"):
        PolicyExpert(act=lambda o, k: o, env_name="nav2d", obs_size=4, action_size=2, identity=" ")


def test_a_policy_without_observation_statistics_refuses_the_expert_input_scaling(nav2d):
    expert = resolve_expert("nav2d", "pd_policy:NAV2D_PD").expert
    algorithm = get_algorithm("bc")
    with pytest.raises(ValueError, match="obs_normalizer = 'expert'.*has none; allowed for it: 'none' or 'demos'"):
        make_run(nav2d, expert, gate=algorithm.make_gate(), config=LoopConfig(obs_normalizer="expert",
                                                                             episode_length=20))


def test_a_sweep_runs_with_a_policy_expert_its_tube_and_demonstrations_counted(tmp_path):
    config = SweepConfig(name="pd", env="nav2d", expert="pd_policy:NAV2D_PD", seeds=(0,), algorithms=("tube",),
                         loop=LOOP, tube=TubeSettings(batch_size=64), novice="best")
    rows = load_results(run_sweep(config, tmp_path / "run").root)
    row = rows.iloc[0]
    assert len(rows) == 1 and row["tube/expert_calls"] >= 3 * 64 * 40 and row["data/demo_queries"] > 0
    assert row["tube/converged"]
    # The same policy resumes with its stored tube; another identity would be another tube and other cells.
    run_sweep(config, tmp_path / "run")
    other = dataclasses.replace(config, expert="pd_policy:make_nav2d_pd")
    with pytest.raises(ValueError, match="another config"):
        run_sweep(other, tmp_path / "run")
    # certify-run finds the tube's expert by its 'module:attr' and certifies the kept novice against its tube.
    from tubedagger.experiments.certify_run import certify_run

    certificate = certify_run(tmp_path / "run", allow_unconverged=True)
    assert (tmp_path / "run" / "certificate").is_dir() and certificate is not None


def test_the_experts_guide_example_runs_as_printed():
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "experts.md").read_text()
    code = next(block for block in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "PolicyExpert(" in block)
    scope = {}
    exec(compile(code, "docs/experts.md (PolicyExpert)", "exec"), scope)
    expert = scope["EXPERT"]
    assert isinstance(expert, PolicyExpert) and expert.env_name == "nav2d"
    assert expert.policy()(jax.numpy.zeros(4), jax.random.PRNGKey(0)).shape == (2,)


def test_tube_compute_takes_a_policy_expert_on_the_command_line(tmp_path):
    from tubedagger.cli import main
    from tubedagger.tube.io import load_tube

    out = tmp_path / "pd.npz"
    assert main(["tube", "compute", "--env", "nav2d", "--expert", "pd_policy:NAV2D_PD", "--out", str(out),
                 "--batch-size", "64", "--horizon", "20"]) == 0
    tube, meta = load_tube(out)
    assert tube.horizon == 20 and meta["expert_path"] == "pd_policy:NAV2D_PD"
    assert meta["expert_hash"] == resolve_expert("nav2d", "pd_policy:NAV2D_PD").sha256
    # The tube's expert is the policy, named by its 'module:attr': `play --tube` runs it as the gate's novice.
    assert main(["play", "pd_policy:NAV2D_PD", "--env", "nav2d", "--tube", str(out), "--episodes", "2"]) == 0


def test_eval_expert_and_play_take_a_policy_expert_on_a_registered_env(tmp_path, capsys):
    from tubedagger.cli import main

    assert main(["eval-expert", "pd_policy:NAV2D_PD", "--env", "nav2d", "--episodes", "3"]) == 0
    assert "nav2d: return" in capsys.readouterr().out
    figure = tmp_path / "paths.png"
    assert main(["play", "pd_policy:NAV2D_PD", "--env", "nav2d", "--episodes", "2", "--figure", str(figure)]) == 0
    assert figure.stat().st_size > 0 and "nav2d" in capsys.readouterr().out
    assert main(["eval-expert", "pd_policy:NAV2D_PD"]) == 2
    assert "is a policy expert's 'module:attr'; give its env with --env ENV" in capsys.readouterr().err
    assert main(["play", "pd_policy:ENV_UNITS", "--env", "nav2d"]) == 2
    assert "outside the loop's [-1, 1] action units" in capsys.readouterr().err
