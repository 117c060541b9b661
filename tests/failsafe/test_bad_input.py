"""Bad input through the command line: exit 2, one line naming the value and what is allowed, no traceback,
and the working folder left as it was. A table of cases; each runs `tubedagger.cli.main` in-process."""

import json
import os
import re
from pathlib import Path

import pytest

from tubedagger.cli import main
from tubedagger.experts import save_expert, shipped_expert_path

NAV = str(shipped_expert_path("nav2d"))


def snapshot(root: Path) -> dict:
    """Every file and folder under `root` with its size and modification time."""
    found = {}
    for folder, folders, files in os.walk(root):
        for name in folders + files:
            path = Path(folder) / name
            stat = path.stat()
            found[str(path.relative_to(root))] = (path.is_dir(), stat.st_size, stat.st_mtime_ns)
    return found


@pytest.fixture(scope="module")
def ode_tube(tmp_path_factory):
    """A small Van der Pol tube file (an ODE tube: no env, no expert)."""
    path = tmp_path_factory.mktemp("ode") / "vdp.npz"
    assert main(["tube", "compute", "--system", "van_der_pol", "--duration", "0.2", "--dt", "0.05",
                 "--batch-size", "16", "--out", str(path), "--allow-unconverged"]) == 0
    return path


@pytest.fixture
def workdir(tmp_path, monkeypatch, ode_tube):
    """A working folder with what the cases need: a file, a folder, a damaged checkpoint, a pickle for
    inverted_pendulum."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "precious.txt").write_text("mine")
    (tmp_path / "folder").mkdir()
    from tests_failsafe_helpers import random_expert  # noqa: F401  (see conftest: on sys.path)

    expert = random_expert(obs_size=4, action_size=1, env="inverted_pendulum")
    save_expert(expert, tmp_path / "bad-ckpt")
    config = json.loads((tmp_path / "bad-ckpt" / "expert.json").read_text())
    config["network"]["obs_size"] = "four"
    (tmp_path / "bad-ckpt" / "expert.json").write_text(json.dumps(config))
    from brax.io import model

    model.save_params(str(tmp_path / "ip.pkl"), (expert.normalizer, expert.policy_params, {}))
    import shutil

    shutil.copy(ode_tube, tmp_path / "vdp.npz")
    (tmp_path / "binary.toml").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    (tmp_path / "low.toml").write_text('name = "x"\nenv = "nav2d"\nalgorithms = ["tube"]\n[params.tube]\n'
                                       'beta_minus = "low"\n')
    (tmp_path / "nan-boxes.json").write_text("[[NaN, 0, 1, 1]]")
    (tmp_path / "cut-boxes.json").write_text("[[1, 2,")
    return tmp_path


CASES = [
    # (argv, what the message must contain: a string, or a compiled pattern it must match)
    (["train-expert", "nav2d", "out", "--timesteps", "0"], "num_timesteps (--timesteps) = 0; allowed: an integer >= 1"),
    (["train-expert", "nav2d", "out", "--timesteps", "100"], "num_timesteps (--timesteps) = 100; allowed: at least one PPO update"),
    (["train-expert", "nav2d", "out", "--num-envs", "0"], "num_envs (--num-envs) = 0; allowed: an integer >= 1"),
    (["train-expert", "nav2d", "out", "--num-envs", "-3"], "num_envs (--num-envs) = -3"),
    (["train-expert", "nav2d", "out", "--num-envs", "3"], "num_envs (--num-envs) = 3; allowed: a divisor of"),
    (["train-expert", "nav2d", "out", "--eval-episodes", "0"], "eval_episodes (--eval-episodes) = 0; allowed: an integer >= 1"),
    (["train-expert", "nav2d", "out", "--seed", "-1"], "--seed -1; allowed: an integer >= 0"),
    (["train-expert", "nav2d", "typo/out"], "folder typo does not exist; create it first"),
    (["train-expert", "nav2d", "precious.txt", "--overwrite"], "precious.txt is a file, not a folder"),
    (["train-expert", "nav2d", "precious.txt/out"], "precious.txt is a file, not a folder"),
    (["train-expert", "nav2d", "folder"], "folder already exists; pass --overwrite"),
    (["eval-expert", NAV, "--episodes", "-3"], re.compile(r"episodes[ =]+-3.*>= 1")),
    (["eval-expert", NAV, "--episodes", "0"], re.compile(r"episodes[ =]+0.*>= 1")),
    (["eval-expert", NAV, "--seed", "-2"], re.compile(r"seed[ =]+-2.*>= 0")),
    (["eval-expert", "bad-ckpt"], "bad-ckpt/expert.json: network obs_size = 'four'; allowed: an integer >= 1"),
    (["eval-expert", "nowhere"], re.compile(r"nowhere.*(no expert checkpoint|neither a checkpoint)")),
    (["import-expert", "ip.pkl", "out", "--env", "nav2d"], "ip.pkl has obs/action sizes (4, 1) but --env nav2d has (4, 2)"),
    (["import-expert", "missing.pkl", "out", "--env", "nav2d"], "no pickle file at missing.pkl"),
    (["import-expert", "ip.pkl", "out", "--env", "pendulumm"], "pendulumm"),
    (["tube", "compute", "--system", "van_der_pol", "--dt", "0", "--out", "t.npz"], re.compile(r"dt[ =]+0(\.0)?[;,].*> 0")),
    (["tube", "compute", "--system", "van_der_pol", "--dt", "-0.01", "--out", "t.npz"], re.compile(r"dt[ =]+-0.01.*> 0")),
    (["tube", "compute", "--system", "van_der_pol", "--duration", "0", "--out", "t.npz"], re.compile(r"duration[ =]+0(\.0)?[;,].*> 0")),
    (["tube", "compute", "--system", "van_der_pol", "--dt", "5", "--out", "t.npz"], re.compile(r"--dt 5; allowed: at most the duration")),
    (["tube", "compute", "--system", "van_der_pol", "--dt", "1e-9", "--out", "t.npz"], re.compile(r"steps; allowed: at most 1000000")),
    (["sweep", "nav2d", "typo/run"], "folder typo does not exist; create it first"),
    (["sweep", "nav2d", "precious.txt"], "precious.txt is a file, not a folder"),
    (["sweep", "nav2d", "bad-ckpt"], "bad-ckpt exists and is not a tubedagger run folder"),
    (["report", "folder"], "folder has no store.json"),
    (["sweep", "binary.toml", "run"], "binary.toml is not a text file"),
    (["sweep", "low.toml", "run"], "[params.tube] beta_minus = 'low'; allowed: a real number"),
    (["tube", "check", "vdp.npz", "--unsafe", "nan-boxes.json"], "box 0 = [nan, 0.0, 1.0, 1.0] has entry 0 = nan"),
    (["tube", "check", "vdp.npz", "--unsafe", "cut-boxes.json"], "--unsafe cut-boxes.json: not a JSON table"),
    (["tube", "check", "vdp.npz", "--unsafe", "nan,0,1,1"], "has entry 0 = nan; allowed: finite numbers"),
]


@pytest.mark.parametrize("argv, expected", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_exits_2_with_one_line_and_changes_nothing(workdir, capsys, argv, expected):
    before = snapshot(workdir)
    code = main(argv)
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if line.startswith("tubedagger: error:")]
    assert code == 2, captured.err
    assert "Traceback" not in captured.err + captured.out
    assert len(errors) == 1, captured.err
    assert (expected.search(errors[0]) if isinstance(expected, re.Pattern) else expected in errors[0]), errors[0]
    assert snapshot(workdir) == before
