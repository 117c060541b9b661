"""CLI smoke tests, run in-process (a subprocess would re-import JAX each time; two tests need a fresh one)."""

import io
import subprocess
import sys
import warnings

import pytest

from tubedagger.cli import main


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

    assert {"demo", "sweep", "report", "envs", "train-expert", "eval-expert", "import-expert", "tube",
            "certify-run"} <= set(COMMANDS)
    for command in COMMANDS:
        assert command in out, command
    from tubedagger.cli_tube import TUBE_COMMANDS

    with pytest.raises(SystemExit) as exit_:
        main(["tube", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for command in TUBE_COMMANDS:
        assert command in out, command
    from tubedagger.cli import tube

    assert all(name in tube.__doc__ for name in TUBE_COMMANDS)  # the top-level summary names every tube command


def test_version_prints_the_package_version(capsys):
    from tubedagger import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"tubedagger {__version__}\n"


def test_train_expert_help_documents_every_option(capsys):
    with pytest.raises(SystemExit):
        main(["train-expert", "--help"])
    out = capsys.readouterr().out
    for option in ("--seed", "--timesteps", "--num-envs", "--backend", "--obs-mask", "--eval-episodes", "--overwrite"):
        assert option in out


def test_envs_lists_static_facts_without_building_an_env(capsys, monkeypatch):
    import tubedagger.envs.registry as registry
    import tubedagger.experts.train  # noqa: F401  imported first: a module imported under the patch would keep it


    def no_build(*args, **kwargs):
        raise AssertionError("tubedagger envs built an env")

    monkeypatch.setattr(registry, "make_env", no_build)
    monkeypatch.setattr("brax.envs.get_environment", no_build)
    monkeypatch.setattr(registry.EnvSpec, "build", no_build)
    code, out, _ = run(capsys, "envs")
    assert code == 0
    lines = out.splitlines()
    header = next(line for line in lines if "name" in line and "obs" in line)
    assert "dt [s]" in header and "expert" in header  # markup brackets print literally
    # Piped (capsys is no terminal): full names, one line per env, with the spec's facts.
    pendulum = next(line for line in lines if "inverted_double_pendulum" in line).split("│")
    assert [c.strip() for c in pendulum[2:6]] == ["8", "1", "6", "0.02"]
    nav = next(line for line in lines if " nav2d " in line)
    assert "shipped" in nav and "shipped" in next(line for line in lines if " inverted_pendulum " in line)
    assert "shipped" not in next(line for line in lines if " ant " in line)
    assert "7000" in out and "244" in out  # ant's solved reward, humanoid's observation size


def test_tables_never_cut_names_and_print_brackets_literally():
    from rich.console import Console

    from tubedagger.cli import print_table

    for width in (30, 200):
        file = io.StringIO()
        narrow = Console(file=file, width=width, force_terminal=True, color_system=None)
        print_table(("name [unit]", "value [s]"), [("inverted_double_pendulum", "[bold]0.02"), ("x", "1")],
                    title="t [s]", out=narrow)
        text = file.getvalue()
        assert "inverted_double_pendulum" in text and "[bold]0.02" in text and "value [s]" in text, text
        assert "…" not in text


def test_eval_expert_takes_a_shipped_name(capsys):
    code, out, _ = run(capsys, "eval-expert", "nav2d", "--episodes", "4")
    assert code == 0 and "nav2d: return" in out and "±" in out and "over 4 episodes" in out
    code, _, err = run(capsys, "eval-expert", "navv")
    assert code == 2 and "'navv' is neither a checkpoint path, a shipped expert nor a policy expert's 'module:attr'; shipped: nav2d" in err
    assert len(err.strip().splitlines()) == 1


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


def _fresh_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env={**__import__("os").environ, "TUBEDAGGER_COMPILATION_CACHE": "off"})


def test_help_imports_neither_jax_nor_brax_and_has_readable_metavars():
    code = """
import sys
from tubedagger.cli import main
for argv in (["--help"], ["train-expert", "--help"], ["eval-expert", "--help"], ["sweep", "--help"],
             ["demo", "--help"], ["envs", "--help"], ["report", "--help"], ["import-expert", "--help"],
             ["tube", "--help"], ["tube", "compute", "--help"], ["tube", "diagnose", "--help"],
             ["tube", "show", "--help"], ["tube", "certify", "--help"]):
    try:
        main(argv)
    except SystemExit as exit_:
        assert exit_.code == 0, argv
heavy = sorted(m for m in ("jax", "brax", "mujoco", "pandas", "matplotlib") if m in sys.modules)
print("HEAVY", heavy)
"""
    done = _fresh_python(code)
    assert done.returncode == 0, done.stderr
    assert "HEAVY []" in done.stdout
    assert "{None}" not in done.stdout
    assert "--expert NAME|PATH" in done.stdout and "NAME|CHECKPOINT" in done.stdout
    assert "--timesteps STEPS" in done.stdout and "--obs-mask MASK" in done.stdout
    assert "--initial-set {sphere,ball,reset}" in done.stdout and "--statement {joint,per-step}" in done.stdout


def test_third_party_noise_is_silenced_at_the_cli_edge_only():
    # A fresh process: mujoco.mjx's "Failed to import warp" lines are printed on its first import.
    done = _fresh_python("from tubedagger.cli import main; import sys; sys.exit(main(['envs']))")
    assert done.returncode == 0, done.stderr
    assert "Failed to import" not in done.stdout + done.stderr
    assert "inverted_double_pendulum" in done.stdout
    assert "not actively being maintained" not in done.stderr and "Traceback" not in done.stderr


def test_mujoco_mjx_imported_after_the_cli_is_quiet_and_not_imported_before():
    # The hook captures mujoco.mjx's stdout on its first import, wherever that happens (Brax, our envs); a
    # command that never needs it (an ODE tube) does not pay for the import.
    done = _fresh_python("import sys\nfrom tubedagger.warning_filters import quiet_third_party\nquiet_third_party()\n"
                         "print('MJX', 'mujoco.mjx' in sys.modules)\nimport mujoco.mjx\nprint('AFTER', mujoco.mjx.__name__)")
    assert done.returncode == 0, done.stderr
    assert "MJX False" in done.stdout and "AFTER mujoco.mjx" in done.stdout
    assert "Failed to import" not in done.stdout + done.stderr


def test_mujoco_warning_handler_is_installed_on_its_first_import_not_before():
    done = _fresh_python(
        "import sys\nfrom tubedagger.warning_filters import quiet_third_party\nquiet_third_party()\n"
        "print('MUJOCO', 'mujoco' in sys.modules)\nimport mujoco\n"
        "mujoco.MjModel.from_xml_string('<mujoco><compiler settotalmass=\"2\"/><worldbody><body><joint/>'\n"
        "                               '<geom size=\"0.1\"/></body></worldbody></mujoco>')\n"
        "mujoco.get_mju_user_warning()('Nan, Inf or huge value in QACC at DOF 0')")
    assert done.returncode == 0, done.stderr
    assert "MUJOCO False" in done.stdout
    assert "settotalmass" not in done.stdout + done.stderr
    assert "MuJoCo warning: Nan, Inf or huge value in QACC at DOF 0" in done.stderr


def test_known_warnings_are_dropped_and_ours_kept(capfd):
    import mujoco

    from tubedagger.cli import collected_warnings
    from tubedagger.warning_filters import quiet_third_party

    quiet_third_party()
    with collected_warnings() as caught:
        warnings.warn("Brax System, piplines and environments are not actively being maintained. Please see MJX",
                      UserWarning)
        warnings.warn("JAXopt is no longer maintained. See https://docs.jax.dev", DeprecationWarning)
        warnings.warn("our own: the tube did not converge", UserWarning)
        warnings.warn("Brax System, piplines ... but as a RuntimeWarning", RuntimeWarning)
    assert [str(w.message) for w in caught] == ["our own: the tube did not converge",
                                                 "Brax System, piplines ... but as a RuntimeWarning"]
    # MuJoCo's compiler warning about Brax's halfcheetah XML is dropped; any other MuJoCo warning is shown.
    mujoco.MjModel.from_xml_string('<mujoco><compiler settotalmass="2"/><worldbody><body><joint/>'
                                   '<geom size="0.1"/></body></worldbody></mujoco>')
    mujoco.get_mju_user_warning()("Nan, Inf or huge value in QACC at DOF 0")
    out, err = capfd.readouterr()
    assert "settotalmass" not in out + err
    assert "MuJoCo warning: Nan, Inf or huge value in QACC at DOF 0" in err


def test_sweep_refused_while_validated_prints_only_its_error(capsys, tmp_path):
    code, out, err = run(capsys, "sweep", "ant", str(tmp_path / "x"))
    assert code == 2 and "has no shipped expert" in err and len(err.strip().splitlines()) == 1
    assert "FranzKnut/jax_rl_util" in err and "import-expert" in err  # where a user gets the paper's experts
    assert "started" not in out and out.strip() == ""
    assert not (tmp_path / "x").exists()


def test_a_sweep_with_nothing_left_says_all_cells_done(capsys, tmp_path, monkeypatch):
    import tubedagger.experiments as experiments
    from tubedagger.experiments import ResultsStore

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent / "experiments"))
    try:
        from test_report import cell_rows
    finally:
        sys.path.pop(0)
    calls = []

    def finished_sweep(config, out, *, progress, **kwargs):
        # As run_sweep on a complete run folder: every cell stored, so no event at all.
        calls.append(config.name)
        store = ResultsStore(out, create=True)
        if not store.cells():
            for seed in (0, 1):
                rows = cell_rows("bc", "", float("nan"), float("nan"), seed, [10.0, 20.0])
                store.write(rows["cell_id"][0], rows)
        return store

    monkeypatch.setattr(experiments, "run_sweep", finished_sweep)
    code, out, _ = run(capsys, "sweep", "nav2d", str(tmp_path / "run"))
    assert code == 0 and calls == ["nav2d-paper"]  # the preset
    assert "all 2 cells done: nothing left to run" in out and "started" not in out
    assert "2 cells in" in out and "(0 run now)" in out


def test_certify_says_what_the_margin_and_tolerance_are(capsys, tmp_path):
    import numpy as np

    from tubedagger.tube import ball_tube, save_tube

    centers = np.zeros((3, 2))
    inner = save_tube(ball_tube(np.arange(3.0), centers, 0.5), tmp_path / "in.npz", {})
    outer = save_tube(ball_tube(np.arange(3.0), centers, 1.0), tmp_path / "out.npz", {})
    code, out, _ = run(capsys, "tube", "certify", str(inner), str(outer), "--tol", "1e-6")
    assert code == 0
    assert "smallest margin +0.5 at step 0" in out  # a ball of radius 0.5 in one of 1: half the radius to spare
    assert "a fraction of the expert slice's radius, unitless" in out and ">= -1e-06 (the tolerance --tol" in out
    code, _, err = run(capsys, "tube", "certify", str(inner), str(outer), "--tol", "-1")
    assert code == 2 and "--tol -1.0; it must be in [0, 1)" in err


def test_tube_compute_and_sweep_take_a_shipped_expert_name(capsys, tmp_path):
    # The name resolves to the shipped checkpoint: nav2d's expert is then refused for another env, by name.
    code, _, err = run(capsys, "tube", "compute", "--env", "inverted_pendulum", "--expert", "nav2d",
                       "--out", str(tmp_path / "t.npz"))
    assert code == 2 and "shipped/nav2d was trained on 'nav2d', not 'inverted_pendulum'" in err
    code, _, err = run(capsys, "sweep", "nav2d", str(tmp_path / "run"), "--expert", "navv")
    assert code == 2 and "'navv' is neither a checkpoint path, a shipped expert nor a policy" in err
    assert not (tmp_path / "t.npz").exists() and not (tmp_path / "run").exists()


def test_a_command_turns_the_compilation_cache_on_after_parsing(tmp_path):
    # `--help` and bad arguments exit before any command runs, so they import no jax (see the help test);
    # a command that runs gets the cache the environment names.
    folder = tmp_path / "cli-cache"
    code = ("import sys\nfrom tubedagger.cli import main\n"
            "assert main(['envs']) == 0\n"
            "import jax\nprint('CACHE', jax.config.jax_compilation_cache_dir)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env={**__import__("os").environ, "TUBEDAGGER_COMPILATION_CACHE": str(folder)})
    assert done.returncode == 0, done.stderr
    assert f"CACHE {folder}" in done.stdout and folder.is_dir()


def test_sweep_out_with_a_missing_parent_needs_parents(capsys, tmp_path):
    out = tmp_path / "runs" / "x"
    assert main(["sweep", "nav2d", str(out)]) == 2
    assert "does not exist; create it first" in capsys.readouterr().err and not (tmp_path / "runs").exists()


def test_help_joins_each_argument_description_into_one_line(capsys):
    """An Args entry wrapped in the source is one line for tyro, so --help wraps it at the terminal's width
    (host-run's --terminated-is-failure broke after "end on a" before)."""
    from tubedagger.cli_common import one_line_arguments

    doc = """Title.

    Args:
        first: One sentence
            that goes on.

            A paragraph of its own.
        second: Short.

    Returns:
        nothing
          at all.
    """
    assert one_line_arguments(doc).splitlines() == [
        "Title.", "", "Args:", "    first: One sentence that goes on.", "", "        A paragraph of its own.",
        "    second: Short.", "", "Returns:", "    nothing", "      at all."]
    import docstring_parser  # what tyro parses a command's docstring with

    from tubedagger.cli import COMMANDS, prepare
    from tubedagger.cli_tube import TUBE_COMMANDS

    for name, command in {**COMMANDS, **{f"tube {n}": c for n, c in TUBE_COMMANDS.items()}}.items():
        prepare(command)  # as main does before tyro reads it
        for param in docstring_parser.parse(command.__doc__ or "").params:
            assert "\n" not in (param.description or ""), (name, param.arg_name)


def test_help_states_each_default_once(capsys):
    """An option whose None stands for a default in words says that default, once, not "(default: None)" too."""
    import re

    from tubedagger.cli import COMMANDS
    from tubedagger.cli_tube import TUBE_COMMANDS

    commands = [[name] for name in COMMANDS] + [["tube", name] for name in TUBE_COMMANDS]
    for argv in commands:
        with pytest.raises(SystemExit):
            main([*argv, "--help"])
        text = " ".join(capsys.readouterr().out.replace("│", " ").split())
        assert not re.search(r"\(default: [^)]*\)\.? \(default: ", text), argv


def test_help_prints_each_field_docstring_paragraph_on_one_line():
    """Dataclass fields (host-run's LoopConfig options) read as sentences, not broken where the source broke
    them (tyro kept the breaks of indented continuation lines); in a fresh process, as tyro caches them."""
    import os
    import subprocess
    import sys

    from tubedagger.cli_common import one_line_paragraphs

    assert one_line_paragraphs("One\n    line.\n\n    Two:\n    - a\n      b\n    | c |") == \
        "One line.\n\nTwo:\n- a b\n| c |"
    done = subprocess.run([sys.executable, "-m", "tubedagger.cli", "host-run", "--help"], capture_output=True,
                          text=True, timeout=300, env={**os.environ, "COLUMNS": "400"})
    assert done.returncode == 0, done.stderr
    text = " ".join(done.stdout.split())  # the help's own box drawing aside, one line per option at 400 columns
    assert "has reached the solved reward in this many consecutive evaluations" in done.stdout, text[:2000]
    assert '"none" (the default: the observations as the env gives them), "demos"' in done.stdout
