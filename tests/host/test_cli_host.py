"""`tubedagger host-collect | host-tube | host-run` in-process on the toy env: files, store, report, resume, errors."""

import flaky_expert
import numpy as np
import pytest
from conftest import TOY_ID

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
    assert "expert asked vs acted until solved" in text
    assert not list((out / "host").glob("*.progress.npz"))  # the cells are in the store now
    import pandas as pd

    rows = pd.concat(pd.read_parquet(p) for p in (out / "results").glob("*.parquet"))
    assert set(rows["algorithm"]) == {"tube", "bc"} and set(rows["env"]) == {TOY_ID}
    assert {"collect/expert_queries", "run/expert_queries_until_solved"} <= set(rows.columns)
    np.testing.assert_array_equal(rows[rows["algorithm"] == "bc"]["collect/expert_queries"], 0)
    code, _, _ = run(capsys, "report", out)
    assert code == 0 and "Expert queries" in (out / "report" / "report.md").read_text()
    calls = flaky_expert.calls
    assert run(capsys, *argv)[0] == 0 and flaky_expert.calls == calls  # finished cells are not run again
    code, _, err = run(capsys, *argv, "--sigma", "0.2")
    assert code == 2 and "holds another host run (sigma differ)" in err


@pytest.mark.parametrize("argv, words", [
    (["host-run", "NoSuchEnv-v3", "OUT", "--expert", "tubedagger.host.toy:point_mass_expert", "--algorithms", "bc"],
     "does not know the env id 'NoSuchEnv-v3'"),
    (["host-run", TOY_ID, "OUT", "--expert", "no_such_module_xyz:f", "--algorithms", "bc"],
     "module 'no_such_module_xyz' does not import"),
    (["host-run", TOY_ID, "OUT", "--expert", "tubedagger.host.toy:point_mass_expert"], "needs a tube"),
    (["host-run", TOY_ID, "OUT", "--expert", "tubedagger.host.toy:point_mass_expert", "--algorithms", "nope"],
     "unknown algorithm 'nope'"),
    (["host-run", "CartPole-v1", "OUT", "--expert", "tubedagger.host.toy:point_mass_expert", "--algorithms", "bc"],
     "discrete: not supported"),
    (["host-collect", TOY_ID, "OUT.npz", "--expert", "tubedagger.host.toy:point_mass_expert", "--episodes", "0"],
     "episodes = 0"),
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
