"""CLI smoke tests, run in-process (a subprocess would re-import JAX each time)."""

import pytest

from tubedagger.cli import main
from tubedagger.experts import shipped_expert_path


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    from tubedagger.cli import COMMANDS

    assert len(COMMANDS) == 8
    for command in COMMANDS:
        assert command in out, command
    from tubedagger.cli_tube import TUBE_COMMANDS

    with pytest.raises(SystemExit) as exit_:
        main(["tube", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for command in TUBE_COMMANDS:
        assert command in out, command


def test_train_expert_help_documents_every_option(capsys):
    with pytest.raises(SystemExit):
        main(["train-expert", "--help"])
    out = capsys.readouterr().out
    for option in ("--seed", "--timesteps", "--num-envs", "--backend", "--obs-mask", "--eval-episodes", "--overwrite"):
        assert option in out


def test_envs_lists_sizes_and_thresholds(capsys):
    code, out, _ = run(capsys, "envs")
    assert code == 0
    assert "nav2d" in out and "inverted_pendu" in out  # rich may shorten long names to the terminal width
    assert "7000" in out and "244" in out  # ant's solved reward, humanoid's observation size


def test_eval_expert_prints_mean_and_std(capsys):
    code, out, _ = run(capsys, "eval-expert", str(shipped_expert_path("nav2d")), "--episodes", "4")
    assert code == 0 and "nav2d: return" in out and "±" in out and "over 4 episodes" in out


def test_unknown_env_exits_2_with_the_valid_names(capsys, tmp_path):
    code, _, err = run(capsys, "train-expert", "antt", str(tmp_path / "x"))
    assert code == 2 and "unknown environment 'antt'" in err and "nav2d" in err
    assert not (tmp_path / "x").exists()


def test_existing_output_is_refused(capsys, tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    code, _, err = run(capsys, "train-expert", "nav2d", str(tmp_path / "x"))
    assert code == 2 and "--overwrite" in err
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"


def test_missing_checkpoint_exits_2(capsys, tmp_path):
    code, _, err = run(capsys, "eval-expert", str(tmp_path / "none"))
    assert code == 2 and "no expert checkpoint" in err


def test_import_expert_converts_a_pickle(capsys, tmp_path):
    from brax.io import model

    from tubedagger.experts import load_shipped_expert

    expert = load_shipped_expert("nav2d")
    model.save_params(str(tmp_path / "nav.ckpt"), (expert.normalizer, expert.policy_params, {}))
    code, out, _ = run(capsys, "import-expert", str(tmp_path / "nav.ckpt"), str(tmp_path / "conv"), "--env", "nav2d")
    assert code == 0 and (tmp_path / "conv" / "expert.json").exists()
    code, out, _ = run(capsys, "eval-expert", str(tmp_path / "conv"), "--episodes", "2")
    assert code == 0 and "nav2d: return 19" in out  # the shipped expert returns ~192


def test_sweep_executor_choices_are_the_sweeps_own():
    import inspect
    import typing

    from tubedagger.cli import sweep
    from tubedagger.experiments.sweep import EXECUTORS

    annotation = inspect.signature(sweep).parameters["executor"].annotation
    assert typing.get_args(eval(annotation, vars(__import__("tubedagger.cli").cli))) == EXECUTORS


def test_a_failed_operation_exits_1_with_the_file_and_ctrl_c_exits_130(capsys, tmp_path, monkeypatch):
    import tubedagger.cli as cli

    def denied():
        raise PermissionError(13, "Permission denied", str(tmp_path / "x"))

    def interrupted():
        raise KeyboardInterrupt

    for command, code, message in ((denied, 1, f"{tmp_path / 'x'}: Permission denied"),
                                   (interrupted, 130, "interrupted")):
        monkeypatch.setitem(cli.COMMANDS, "envs", command)
        assert main(["envs"]) == code
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
