"""`tubedagger host-collect | host-tube | host-run` in-process on the toy env: files, store, report, resume, errors."""

import flaky_expert
import numpy as np
import pytest
from conftest import TOY_ID, assert_refused_in_one_line

from tubedagger.cli import main

SMALL = ["--iterations", "2", "--eval-episodes", "2", "--expert-episodes", "1", "--train-steps", "20",
         "--obs-normalizer", "none"]


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_collect_tube_run_report_and_resume_after_the_expert_failed(tmp_path, capsys):
    rec, tube, out = tmp_path / "rec.npz", tmp_path / "tube.npz", tmp_path / "run"
    code, text, _ = run(capsys, "host-collect", TOY_ID, rec, "--expert", "tubedagger.host.toy:point_mass_expert",
                        "--episodes", "80", "--action-noise", "0.1")
    assert code == 0 and "80 episodes of up to 30 steps" in text
    code, _, err = run(capsys, "host-collect", TOY_ID, rec, "--expert", "tubedagger.host.toy:point_mass_expert")
    assert code == 2 and "exists" in err  # never overwritten without --overwrite
    code, text, _ = run(capsys, "host-tube", rec, tube)
    assert code == 0 and "recorded start distribution" in text

    flaky_expert.calls, flaky_expert.FAIL_AT = 0, 40  # a tube run and a BC run take >= 60 calls
    argv = ["host-run", TOY_ID, out, "--expert", "flaky_expert:expert", "--algorithms", "tube", "bc",
            "--tube", tube, *SMALL, "--no-report"]  # one report, below: its figures take seconds
    code, _, err = run(capsys, *argv)
    assert code == 1
    assert "the expert raised" in err and "ConnectionError: the teleoperation link dropped" in err
    assert "run the same command again to resume" in err
    assert list((out / "host").glob("*.progress.npz")), "the running cell's progress is kept"
    code, text, _ = run(capsys, *argv)
    assert code == 0 and "2 runs in" in text and "TubeDAgger" in text and "BC" in text
    assert "expert calls: demonstrations, the tube, and the loop until solved" in text
    assert not list((out / "host").glob("*.progress.npz"))  # the cells are in the store now
    import pandas as pd

    rows = pd.concat(pd.read_parquet(p) for p in (out / "results").glob("*.parquet"))
    assert set(rows["algorithm"]) == {"tube", "bc"} and set(rows["env"]) == {TOY_ID}
    assert {"collect/expert_queries", "run/expert_queries_until_solved"} <= set(rows.columns)
    np.testing.assert_array_equal(rows[rows["algorithm"] == "bc"]["collect/expert_queries"], 0)
    # What each run cost the expert: the tube's recorded steps (tube cells only) and the demonstrations' calls.
    from tubedagger.tube.io import load_tube

    recorded_steps = load_tube(tube)[1]["expert_calls"]
    assert 0 < recorded_steps <= 80 * 30
    np.testing.assert_array_equal(rows[rows["algorithm"] == "tube"]["tube/expert_calls"], recorded_steps)
    assert rows[rows["algorithm"] == "bc"]["tube/expert_calls"].isna().all()
    np.testing.assert_array_equal(rows["run/demo_queries"], rows["data/demo_queries"])
    assert (rows["run/demo_queries"] > 0).all()
    code, _, _ = run(capsys, "report", out)
    assert code == 0 and "Expert queries" in (out / "report" / "report.md").read_text()
    calls = flaky_expert.calls
    assert run(capsys, *argv)[0] == 0 and flaky_expert.calls == calls  # finished cells are not run again
    code, _, err = run(capsys, *argv, "--sigma", "0.2")
    assert code == 2 and "holds another host run (sigma differ)" in err


@pytest.mark.parametrize("argv, words", [
    (["host-run", "NoSuchEnv-v3", "OUT", "--expert", "tubedagger.host.toy:point_mass_expert", "--algorithms", "bc"],
     "env id 'NoSuchEnv-v3' is neither a Gymnasium id"),
    (["host-run", TOY_ID, "OUT", "--expert", "no_such_module_xyz:f", "--algorithms", "bc"],
     "module 'no_such_module_xyz' does not import"),
    (["host-run", TOY_ID, "OUT", "--expert", "tubedagger.host.toy:point_mass_expert"], "needs a tube"),
    (["host-run", TOY_ID, "OUT", "--expert", "tubedagger.host.toy:point_mass_expert", "--algorithms", "nope"],
     "unknown algorithm 'nope'"),
    (["host-run", "CartPole-v1", "OUT", "--expert", "tubedagger.host.toy:point_mass_expert", "--algorithms", "bc"],
     "discrete: not supported"),
    (["host-collect", TOY_ID, "OUT.npz", "--expert", "tubedagger.host.toy:point_mass_expert", "--episodes", "0"],
     "--episodes 0"),
])
def test_bad_input_exits_2_with_one_line_naming_it(tmp_path, capsys, argv, words):
    argv = [a.replace("OUT", str(tmp_path / "out")) for a in argv]
    code, _, err = run(capsys, *argv)
    assert code == 2 and words in err, err
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.npz").exists()


def test_too_few_recorded_episodes_save_no_tube(tmp_path, capsys):
    rec = tmp_path / "rec.npz"
    assert run(capsys, "host-collect", TOY_ID, rec, "--expert", "tubedagger.host.toy:point_mass_expert",
               "--episodes", "40")[0] == 0
    code, _, err = run(capsys, "host-tube", rec, tmp_path / "tube.npz")
    assert code == 1 and "record at least 63 episodes" in err and not (tmp_path / "tube.npz").exists()
    assert run(capsys, "host-tube", rec, tmp_path / "tube.npz", "--allow-unconverged")[0] == 0


def test_an_expert_that_fails_while_recording_writes_nothing(tmp_path, capsys):
    flaky_expert.calls, flaky_expert.FAIL_AT = 0, 5
    code, _, err = run(capsys, "host-collect", TOY_ID, tmp_path / "rec.npz", "--expert", "flaky_expert:expert",
                       "--episodes", "3")
    assert code == 1 and "in demonstration 0, step 4: ConnectionError" in err and "nothing was written" in err
    assert not (tmp_path / "rec.npz").exists()


@pytest.fixture(scope="module")
def five_dim_files(tmp_path_factory):
    """Recordings of a 5-observation env and their tube: the wrong sizes for the 2-observation toy env."""
    from tubedagger.tube.recorded import make_recordings, save_recordings

    folder = tmp_path_factory.mktemp("five")
    rng = np.random.default_rng(0)
    rec = make_recordings(obs=rng.normal(size=(70, 12, 5)), actions=rng.uniform(-1, 1, (70, 12, 1)),
                          action_low=-np.ones(1), action_high=np.ones(1))
    save_recordings(rec, folder / "rec5.npz")
    assert main(["host-tube", str(folder / "rec5.npz"), str(folder / "tube5.npz")]) == 0
    truncated = folder / "cut.npz"
    truncated.write_bytes((folder / "rec5.npz").read_bytes()[:200])
    return folder


TOY_EXPERT = ["--expert", "tubedagger.host.toy:point_mass_expert"]


@pytest.mark.parametrize("argv, words", [
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--tube", "{five}/tube5.npz"], "of dimension 5, but this env's observation has 2"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--demos", "{five}/rec5.npz"],
     "do not fit the env's observation size 2"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--obs-normalizer", "expert"],
     "--obs-normalizer 'expert' needs an expert with obs_mean and obs_std"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--tube", "{five}/missing.npz"], "--tube {five}/missing.npz: no such file"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--demos", "{five}/missing.npz"],
     "--demos {five}/missing.npz: no such file"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--demos", "{five}/cut.npz"], "cannot read"),
    (["host-run", "nosuchmod_xyz:Foo-v0", "OUT", *TOY_EXPERT, "--algorithms", "bc"],
     "module 'nosuchmod_xyz' does not import (ModuleNotFoundError"),
    (["host-run", TOY_ID, "OUT", "--expert", "flaky_expert:broken_factory", "--algorithms", "bc"],
     "expert factory 'flaky_expert:broken_factory' raised OSError: no joystick found"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT], "needs a tube; pass --tube TUBE.npz"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--beta-plus", "0.2"],
     "--beta-minus/--beta-plus given, but none of --algorithms bc has (beta-, beta+) thresholds; allowed with: "),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--iterations", "0"],
     "--iterations 0; must be an int >= 1"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--stop-after-solved", "0"],
     "--stop-after-solved 0; must be None or an int >= 1"),
    (["host-collect", TOY_ID, "OUT.npz", "--expert", "flaky_expert:broken_factory"], "raised OSError"),
    (["host-collect", "nosuchmod_xyz:Foo-v0", "OUT.npz", *TOY_EXPERT], "module 'nosuchmod_xyz' does not import"),
    (["host-collect", TOY_ID, "OUT.npz", *TOY_EXPERT, "--horizon", "0"], "--horizon 0; allowed: an integer >= 1"),
    (["host-collect", TOY_ID, "OUT.npz", *TOY_EXPERT, "--horizon", "-5"], "--horizon -5; allowed: an integer >= 1"),
    # Every numeric field is range-checked, and the message names the flag the user typed.
    (["host-collect", TOY_ID, "OUT.npz", *TOY_EXPERT, "--seed", "-1"], "--seed -1; allowed: an int >= 0"),
    (["host-collect", TOY_ID, "OUT.npz", *TOY_EXPERT, "--episodes", "-3"], "--episodes -3; allowed: an int >= 1"),
    (["host-collect", TOY_ID, "OUT.npz", *TOY_EXPERT, "--action-noise", "nan"],
     "--action-noise nan; allowed: a finite number >= 0"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--sigma", "-1"],
     "--sigma -1.0; allowed: a finite number >= 0"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--sigma", "inf"],
     "--sigma inf; allowed: a finite number >= 0"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--seeds", "0", "-1"],
     "seeds entry -1; allowed: integers >= 0"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--seeds", "0", "0"],  # one cell id twice
     "--seeds [0, 0]; expected distinct integers, at least one"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "bc"],
     "--algorithms ['bc', 'bc'] lists one twice"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--vector-envs", "0"],
     "--vector-envs 0; allowed: an int >= 1"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "bc", "--solved-reward", "nan"],
     "--solved-reward nan; must be None or a finite number"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "distance", "--beta-minus", "0.9", "--beta-plus", "0.5"],
     "--beta-minus 0.9 > --beta-plus 0.5"),
    (["host-run", TOY_ID, "OUT", *TOY_EXPERT, "--algorithms", "distance", "--beta-plus", "nan"], "--beta-plus nan"),
    (["host-tube", "{five}/rec5.npz", "OUT.npz", "--gamma", "2"], "--gamma 2.0; allowed: in (0, 1)"),
    (["host-tube", "{five}/rec5.npz", "OUT.npz", "--mu", "0.5"], "--mu 0.5; allowed: None or >= 1"),
    (["host-tube", "{five}/rec5.npz", "OUT.npz", "--probe", "-1"], "--probe -1; allowed: an int >= 2"),
    (["host-tube", "{five}/cut.npz", "OUT.npz"], "cannot read {five}/cut.npz as a recordings .npz file"),
    (["host-tube", "{five}/missing.npz", "OUT.npz"], "no recordings file at {five}/missing.npz"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_refusals_of_the_host_commands_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, five_dim_files,
                                                                          argv, words):
    def filled(text):
        return text.replace("OUT", str(tmp_path / "out")).replace("{five}", str(five_dim_files))

    assert_refused_in_one_line(*run(capsys, *[filled(a) for a in argv]), filled(words))
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.npz").exists()


def test_an_expert_that_returns_nothing_is_named_so(tmp_path, capsys):
    code, _, err = run(capsys, "host-collect", TOY_ID, tmp_path / "rec.npz", "--expert", "flaky_expert:forgetful",
                       "--episodes", "2")
    assert code == 1 and "expert returned None" in err and "did the callable forget to return it?" in err
    assert not (tmp_path / "rec.npz").exists()


def test_an_expert_module_in_the_working_folder_resolves_like_python_m(tmp_path):
    """docs/host.md's `--expert my_experts:...` with my_experts.py beside the user, through the console
    script (whose import path starts at its own bin folder, not the working folder)."""
    import shutil
    import subprocess
    import sys

    (tmp_path / "my_experts.py").write_text("from tubedagger.host.toy import point_mass_expert as expert\n")
    script = shutil.which("tubedagger") or str(__import__("pathlib").Path(sys.executable).parent / "tubedagger")
    done = subprocess.run([script, "host-collect", TOY_ID, "rec.npz", "--expert", "my_experts:expert",
                           "--episodes", "2"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "rec.npz").is_file() and "wrote rec.npz: 2 episodes" in done.stdout


def _help(command: str) -> tuple[int, str]:
    import contextlib
    import io

    from tubedagger.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            code = main([command, "--help"])
        except SystemExit as exit:
            code = exit.code
    return code, out.getvalue()


def test_host_run_options_are_the_loop_config_with_its_defaults():
    """host-run's loop options are LoopConfig's fields (generated, not copied): one default each, no privileged
    novice inputs (the observations as they are), in the CLI, the spec and the compiled loop."""
    import dataclasses
    import inspect

    from tubedagger.cli_host import host_run
    from tubedagger.host.experiment import HostRunSpec
    from tubedagger.loop import LoopConfig

    assert LoopConfig().obs_normalizer == "none"
    assert inspect.signature(host_run).parameters["loop"].default == LoopConfig()
    assert HostRunSpec.__dataclass_fields__["loop"].default == LoopConfig()
    flags = {f"--{f.name.replace('_', '-')}" for f in dataclasses.fields(LoopConfig)}
    code, out = _help("host-run")
    assert code == 0 and all(flag in out for flag in flags), sorted(f for f in flags if f not in out)


def test_host_run_keeps_its_novice_writes_tensorboard_logs_and_play_runs_the_novice(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, _ = run(capsys, "host-run", TOY_ID, out, *TOY_EXPERT, "--algorithms", "distance", "bc", *SMALL,
                     "--novice", "best", "--no-terminated-is-failure", "--no-report")
    assert code == 0
    kept = sorted((out / "novices").iterdir())
    assert [p.name for p in kept] == ["distance_seed0"]  # BC learns from the demonstrations only
    assert sorted(p.name for p in (out / "tensorboard").iterdir()) == ["bc_seed0", "distance_seed0"]
    assert all(any(f.name.startswith("events.") for f in p.iterdir()) for p in (out / "tensorboard").iterdir())
    import json

    assert json.loads((out / "host.json").read_text())["terminated_is_failure"] is False
    code, text, _ = run(capsys, "play", kept[0], "--episodes", "2")
    assert code == 0 and "PointMass-v0: return " in text and "over 2 episodes" in text
