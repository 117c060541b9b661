"""SIGKILL at each stage of a real command, then the same command again: the output is either absent or whole,
the rerun finishes (resuming a sweep's stored cells), and no hidden staging debris is left anywhere.

A stage is the first progress line that names it (the CLI's non-terminal log); the process group is killed
the moment that line appears, so the kill lands inside the stage or right after it.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from tests_failsafe_helpers import TINY_SWEEP  # the conftest's

TUBE = ["tube", "compute", "--env", "nav2d", "--batch-size", "64"]


def command(argv, cwd: Path, env: dict, kill_at: str | None = None) -> tuple[int | None, str]:
    """(exit status, or None when killed at the first line holding `kill_at`; the output so far)."""
    proc = subprocess.Popen([sys.executable, "-m", "tubedagger.cli", *map(str, argv)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if kill_at is not None and kill_at in line:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return None, "".join(lines)
    return proc.wait(timeout=900), "".join(lines)


def debris(root: Path) -> list[Path]:
    """Hidden staging siblings (`.<name>.<pid>.<random>.tmp|.new`) anywhere under `root`."""
    return [p for p in root.rglob(".*") if p.name.endswith((".tmp", ".new"))]


@pytest.fixture
def quiet_env():
    """The user's environment, as a terminal would run the command."""
    return dict(os.environ)


@pytest.mark.parametrize("stage", ["compiling", "done"])
def test_a_tube_build_killed_at_each_stage_leaves_no_half_file_and_the_rerun_cleans_up(tmp_path, quiet_env, stage):
    from tubedagger.tube import load_tube

    out = tmp_path / "tube.npz"
    status, _ = command([*TUBE, "--out", out], tmp_path, quiet_env, kill_at=stage)
    if status is None and out.exists():
        load_tube(out)  # a file that exists is whole (written to a staging sibling, then renamed)
    left = debris(tmp_path)
    status, text = command([*TUBE, "--out", out, "--overwrite"], tmp_path, quiet_env)
    assert status == 0, text
    load_tube(out)
    assert not debris(tmp_path)
    for path in left:  # what the killed build left was found and named by the next write
        assert f"removed {path}" in text


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["samples", "compiling program", "tube-obs: done", "cells in"])
def test_a_sweep_killed_at_each_stage_resumes_to_every_cell_with_no_debris(tmp_path, quiet_env, stage):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_SWEEP)
    out = tmp_path / "run"
    status, first = command(["sweep", config, out], tmp_path, quiet_env, kill_at=stage)
    assert status is None, first
    stored_before = len(list((out / "results").glob("*.parquet"))) if (out / "results").is_dir() else 0
    status, text = command(["sweep", config, out], tmp_path, quiet_env)
    assert status == 0, text
    assert len(list((out / "results").glob("*.parquet"))) == 2 and (out / "report" / "report.md").is_file()
    assert f"({2 - stored_before} run now)" in text or (stored_before == 2 and "nothing left to run" in text)
    assert not debris(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["tube (obs)", "compiling program", "What this run shows"])
def test_a_demo_killed_at_each_stage_is_run_again_whole_with_no_debris(tmp_path, quiet_env, stage):
    out = tmp_path / "demo"
    status, first = command(["demo", "--quick", "--out", out], tmp_path, quiet_env, kill_at=stage)
    assert status is None, first
    finished = out.exists()  # killed after the swap-in: a whole run folder, or none at all
    assert not finished or (out / "report" / "report.md").is_file()
    status, text = command(["demo", "--quick", "--out", out, *(["--overwrite"] if finished else [])], tmp_path,
                           quiet_env)
    assert status == 0, text
    assert (out / "report" / "report.md").is_file() and any((out / "novices").iterdir())
    assert not debris(tmp_path)
