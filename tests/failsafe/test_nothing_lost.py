"""Nothing lost: a sweep or a demo killed (SIGKILL, no clean-up) at any moment leaves every stored cell with
its TensorBoard log and resumes to the uninterrupted results; a killed `demo --overwrite` leaves the old run
as it was. Real processes, real kills: slow."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from tubedagger.experiments import load_results

CONFIG = """
name = "kill"
env = "nav2d"
seeds = [0, 1]
algorithms = ["distance"]
[thresholds]
distance = [[0.1, 0.5], [0.5, 1.0]]
[loop]
iterations = 2
eval_episodes = 2
train_steps = 30
expert_episodes = 1
"""


def tubedagger(*args, cwd):
    env = {**os.environ, "TUBEDAGGER_COMPILATION_CACHE": "off"}
    return subprocess.Popen([sys.executable, "-m", "tubedagger.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def kill_when(process, condition, timeout=600):
    start = time.monotonic()
    while not condition():
        if process.poll() is not None or time.monotonic() - start > timeout:
            break
        time.sleep(0.005)
    process.send_signal(signal.SIGKILL)
    process.wait()


def logs(run: Path) -> set[str]:
    folder = run / "tensorboard"
    return {p.name for p in folder.iterdir() if any(f.name.startswith("events.") for f in p.iterdir())} \
        if folder.is_dir() else set()


@pytest.mark.slow
def test_a_sweep_killed_after_its_first_cell_keeps_every_log_and_resumes_to_the_same_rows(tmp_path):
    (tmp_path / "kill.toml").write_text(CONFIG)
    run = tmp_path / "run"
    process = tubedagger("sweep", "kill.toml", "run", cwd=tmp_path)
    kill_when(process, lambda: any((run / "results").glob("*.parquet")) if (run / "results").is_dir() else False)
    stored = load_results(run)
    assert logs(run) >= set(stored["label"])  # the log goes first: no stored cell lacks it
    process = tubedagger("sweep", "kill.toml", "run", cwd=tmp_path)
    assert process.wait(timeout=900) == 0, process.stderr.read()
    resumed = load_results(run)
    process = tubedagger("sweep", "kill.toml", "full", cwd=tmp_path)
    assert process.wait(timeout=900) == 0, process.stderr.read()
    full = load_results(tmp_path / "full")

    def same(frame):
        return frame.drop(columns=["group_seconds"]).sort_values(["cell_id", "iteration"], ignore_index=True)

    pd.testing.assert_frame_equal(same(resumed), same(full), check_exact=True)
    assert logs(run) == set(full["label"]) and len(full["cell_id"].unique()) == 4


@pytest.mark.slow
def test_a_killed_demo_overwrite_leaves_the_old_run_as_it_was(tmp_path):
    process = tubedagger("demo", "--quick", "--out", "demo", cwd=tmp_path)
    assert process.wait(timeout=900) == 0, process.stderr.read()
    old = {str(p.relative_to(tmp_path)): p.read_bytes() for p in (tmp_path / "demo").rglob("*") if p.is_file()}
    process = tubedagger("demo", "--quick", "--out", "demo", "--overwrite", cwd=tmp_path)

    def new_run_started():  # the new run folder is being written beside the old one
        return any(p.name.startswith(".demo.") and any(p.rglob("*.parquet")) for p in tmp_path.iterdir())

    kill_when(process, new_run_started)
    now = {str(p.relative_to(tmp_path)): p.read_bytes() for p in (tmp_path / "demo").rglob("*") if p.is_file()}
    assert now == old
