"""Sweeps on nav2d: cells, resume after an interruption, bad input, the Ray executor."""

import dataclasses
import shutil
import threading

import numpy as np
import pandas as pd
import pytest

from tubedagger.experiments import SweepConfig, StoreError, TubeSettings, load_results, plan, run_sweep
from tubedagger.experiments.expert_tube import resolve_expert
from tubedagger.experiments.sweep import StoreWarning
from tubedagger.io_utils import MissingParentError

# One group of 4 cells (2 threshold pairs x 2 seeds): one compiled program.
SMALL = SweepConfig(name="small", env="nav2d", seeds=(0, 1), algorithms=("distance",),
                    thresholds={"distance": ((0.1, 0.5), (0.5, 1.0))}, tube=TubeSettings(bound="order", batch_size=64),
                    loop={"iterations": 2, "eval_episodes": 2, "train_steps": 30, "expert_episodes": 1})
VOLATILE = ["group_seconds"]  # wall time differs between runs


class Interrupted(Exception):
    pass


def comparable(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.drop(columns=VOLATILE).sort_values(["cell_id", "iteration"], ignore_index=True)


def test_plan_ids_are_stable_and_ignore_the_sweep_name():
    cells = plan(SMALL, "hash")
    assert len(cells) == 4 and len({c.cell_id for c in cells}) == 4
    renamed = dataclasses.replace(SMALL, name="other")
    assert [c.cell_id for c in plan(renamed, "hash")] == [c.cell_id for c in cells]
    assert [c.cell_id for c in plan(SMALL, "other-expert")] != [c.cell_id for c in cells]


def datasets(run_dir):
    """{file name: its arrays} of RUN_DIR/datasets (each cell's aggregated dataset)."""
    from tubedagger.experiments.datasets import read_dataset

    return {p.name: read_dataset(run_dir, p.stem) for p in sorted((run_dir / "datasets").glob("*.npz"))}


def assert_same_datasets(a, b):
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name]["meta"]["rows"] == b[name]["meta"]["rows"] > 0
        for field in a[name]:
            if field != "meta":
                np.testing.assert_array_equal(a[name][field], b[name][field], err_msg=f"{name} {field}")


def tensorboard_logs(run_dir):
    folder = run_dir / "tensorboard"
    return sorted(p.name for p in folder.iterdir() if any(f.name.startswith("events.") for f in p.iterdir()))


def test_resume_after_interruption_gives_the_uninterrupted_store_bit_for_bit(tmp_path):
    """Killed after its first cell, resumed: the same rows exactly, every stored cell with its one log; a
    corrupt cell file is moved aside and computed again, a missing log written again, identically."""
    full_store = run_sweep(SMALL, tmp_path / "full")
    full = comparable(load_results(full_store.root))
    assert len(full) == 4 * 2 and set(full["beta_plus"]) == {0.5, 1.0}
    assert full["collect/switches"].notna().all() and (full["run/best_eval_reward"] > 0).all()
    labels = sorted(full["label"].unique())
    assert tensorboard_logs(tmp_path / "full") == labels

    def interrupt(cell):
        raise Interrupted

    with pytest.raises(Interrupted):
        run_sweep(SMALL, tmp_path / "resumed", after_cell=interrupt)
    stored = load_results(tmp_path / "resumed")
    assert len(stored["cell_id"].unique()) == 1
    assert tensorboard_logs(tmp_path / "resumed") == list(stored["label"].unique())  # the log before the cell
    stored_dataset = datasets(tmp_path / "resumed")
    assert len(stored_dataset) == 1  # the dataset before the cell
    resumed_store = run_sweep(SMALL, tmp_path / "resumed")
    pd.testing.assert_frame_equal(comparable(load_results(resumed_store.root)), full, check_exact=True)
    assert tensorboard_logs(tmp_path / "resumed") == labels
    full_datasets = datasets(tmp_path / "full")
    assert len(full_datasets) == 4
    assert_same_datasets(datasets(tmp_path / "resumed"), full_datasets)  # the stored one kept, the rest added

    # A cell file cut short and a lost log: the rerun recomputes that cell (its whole group), the same.
    victim = sorted((tmp_path / "resumed" / "results").glob("*.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    assert not resumed_store.has(victim.stem)
    with pytest.raises(StoreError, match=f"{victim.name} is unreadable"):
        load_results(tmp_path / "resumed")
    shutil.rmtree(tmp_path / "resumed" / "tensorboard" / labels[-1])
    with pytest.warns(StoreWarning, match="unreadable"):
        run_sweep(SMALL, tmp_path / "resumed")
    assert (victim.parent / (victim.name + ".corrupt")).is_file()
    pd.testing.assert_frame_equal(comparable(load_results(tmp_path / "resumed")), full, check_exact=True)
    assert tensorboard_logs(tmp_path / "resumed") == labels
    assert_same_datasets(datasets(tmp_path / "resumed"), full_datasets)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folders left


def test_a_failed_start_leaves_no_run_folder(tmp_path, monkeypatch):
    """A failure before the cells run (here: building the tube) leaves neither the folder nor a hidden one, so
    the corrected config can use the same folder; a missing parent is refused before any work."""
    from tubedagger.experiments import sweep as sweep_module

    def broken_tube(*args, **kwargs):
        raise ValueError("tube did not converge")

    monkeypatch.setattr(sweep_module, "_tube_for", broken_tube)
    config = dataclasses.replace(SMALL, algorithms=("tube",), thresholds={})
    with pytest.raises(ValueError, match="did not converge"):
        run_sweep(config, tmp_path / "run")
    assert list(tmp_path.iterdir()) == []
    # The tube's group, which waited for the tube, has left: the process can exit (it hung at exit before).
    waiting = [t for t in threading.enumerate() if t.name.startswith("group_")]
    for thread in waiting:
        thread.join(timeout=30)
    assert not [t.name for t in waiting if t.is_alive()]
    with pytest.raises(MissingParentError, match=f"folder {tmp_path / 'typo'} does not exist"):
        run_sweep(SMALL, tmp_path / "typo" / "run")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("mine")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        run_sweep(SMALL, tmp_path / "file")
    assert (tmp_path / "file").read_text() == "mine"


def test_a_folder_with_another_config_is_refused(tmp_path):
    from tubedagger.experiments import ResultsStore
    from tubedagger.experiments.sweep import _check_config_file

    ResultsStore(tmp_path / "run", create=True)
    _check_config_file(tmp_path / "run", SMALL)  # what the first run_sweep writes
    other = dataclasses.replace(SMALL, seeds=(5,))
    with pytest.raises(ValueError, match="another config .*seeds"):
        run_sweep(other, tmp_path / "run")


def test_an_expert_for_another_env_is_refused():
    from tubedagger.experts import shipped_expert_path

    config = dataclasses.replace(SMALL, expert=str(shipped_expert_path("inverted_pendulum")))
    with pytest.raises(ValueError, match="inverted_pendulum"):
        resolve_expert(config.env, config.expert)
    with pytest.raises(ValueError, match="no shipped expert"):
        resolve_expert("ant", None)


@pytest.mark.slow  # ~45 s: Ray's start-up
def test_ray_executor_on_a_local_instance(tmp_path):
    ray = pytest.importorskip("ray")  # installed by the test extra; skipped only without it
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        one = dataclasses.replace(SMALL, thresholds={"distance": ((0.1, 0.5),)}, seeds=(0,))
        store = run_sweep(one, tmp_path / "ray", executor="ray", address="auto")
        local = run_sweep(one, tmp_path / "local")
    finally:
        ray.shutdown()
    pd.testing.assert_frame_equal(comparable(store.read()), comparable(local.read()), check_exact=False, rtol=1e-4,
                                  atol=1e-4)
    from tubedagger.provenance import machine

    assert {store.provenance(c)["machine"]["cpu"] for c in store.cells()} == {machine()["cpu"]}  # the worker's


def _kill_group_workers(stop: threading.Event, kills: list, limit: int) -> None:
    """SIGKILL each Ray worker process that runs a group (its title 'ray::_group_task'), at most `limit`."""
    import os
    import signal
    import time
    from pathlib import Path

    while not stop.is_set() and len(kills) < limit:
        for proc in Path("/proc").iterdir():
            try:
                title = (proc / "cmdline").read_bytes().split(b"\0")[0]
            except OSError:
                continue
            if proc.name.isdigit() and title.startswith(b"ray::_group_task") and int(proc.name) not in kills:
                time.sleep(2.0)  # inside the group: compiling or running
                try:
                    os.kill(int(proc.name), signal.SIGKILL)
                    kills.append(int(proc.name))
                except ProcessLookupError:
                    pass
        time.sleep(0.2)


@pytest.mark.slow  # ~2 min: Ray's start-up, groups run again
def test_a_ray_worker_killed_mid_group_loses_nothing(tmp_path, monkeypatch):
    """A killed worker's group runs again (Ray's retries) to the same rows; a group whose retries are used up is
    named in one error, the other group's cells are stored, and a rerun completes the rest."""
    ray = pytest.importorskip("ray")
    from tubedagger.experiments import ResultsStore, ray_executor
    from tubedagger.experiments.ray_executor import GroupsFailed

    two = dataclasses.replace(SMALL, algorithms=("distance", "bc"), seeds=(0,), thresholds={"distance": ((0.1, 0.5),)})
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        for retries, folder in ((ray_executor.RETRIES, "retried"), (0, "failed")):
            monkeypatch.setattr(ray_executor, "RETRIES", retries)
            stop, kills = threading.Event(), []
            killer = threading.Thread(target=_kill_group_workers, args=(stop, kills, 1), daemon=True)
            killer.start()
            try:
                if retries:
                    run_sweep(two, tmp_path / folder, executor="ray", address="auto")
                else:
                    with pytest.raises(GroupsFailed, match=r"1 group\(s\) failed on Ray.*rerun the same sweep") as no:
                        run_sweep(two, tmp_path / folder, executor="ray", address="auto")
                    assert "\n" not in str(no.value)
                    stored = ResultsStore(tmp_path / folder).cells()
                    assert len(stored) == 1  # the group whose worker lived
                    run_sweep(two, tmp_path / folder, executor="ray", address="auto")  # the rerun completes it
                    assert set(stored) < set(ResultsStore(tmp_path / folder).cells())
            finally:
                stop.set()
                killer.join()
            assert len(kills) == 1 and len(ResultsStore(tmp_path / folder).cells()) == 2
    finally:
        ray.shutdown()
    local = run_sweep(two, tmp_path / "local")
    for folder in ("retried", "failed"):
        pd.testing.assert_frame_equal(comparable(load_results(tmp_path / folder)), comparable(local.read()),
                                      check_exact=False, rtol=1e-4, atol=1e-4)


def test_bad_executor():
    with pytest.raises(ValueError, match="executor 'spark'"):
        run_sweep(SMALL, "/nonexistent", executor="spark")


# --- adding a gate: one definition in this file is enough --------------------


from typing import ClassVar  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from flax import struct  # noqa: E402

from tubedagger.loop import Algorithm, Gate, GateScore, Params, register, unregister  # noqa: E402


@struct.dataclass(kw_only=True)
class FarParams(Params):
    RANGES: ClassVar = {"radius": (0.0, float("inf"))}
    radius: jax.Array | float = 1.0
    """Take over when the position is farther than this from the start."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class FarGate(Gate):
    """A toy gate: doubt = distance of the position from (4, 0), relative to a radius; counts its own steps."""

    name: ClassVar[str] = "far"
    Params: ClassVar[type] = FarParams

    def init_step(self):
        return jnp.zeros((), jnp.int32)  # per-step state: steps seen in this episode

    def score(self, params, state, step_state, ctx, *, spec):
        g = jnp.linalg.norm(ctx.obs[:2] - jnp.array([4.0, 0.0])) / params.radius
        return GateScore(enter=g, leave=g), step_state + 1

    def thresholds(self, params):
        return jnp.float32(1.0), jnp.float32(0.5)


@pytest.fixture
def far_algorithm():
    register(Algorithm(label="FarGate", gate=FarGate, summary="distance from the start"))
    yield
    unregister("far")


def test_a_gate_defined_in_a_test_runs_in_a_sweep(tmp_path, far_algorithm):
    config = SweepConfig(name="far", env="nav2d", seeds=(0,), algorithms=("far",), params={"far": {"radius": 0.25}},
                         loop={"iterations": 1, "eval_episodes": 1, "train_steps": 10, "expert_episodes": 0,
                               "episode_length": 40})
    rows = load_results(run_sweep(config, tmp_path / "far").root)
    assert set(rows["algorithm"]) == {"far"} and len(rows) == 1
    # An untrained novice drifts from the start: the toy gate hands over to the expert, once its score (the
    # distance from (4, 0) over the swept radius 0.25) exceeds 1, and the expert's labels enter the dataset.
    row = rows.iloc[0]
    assert row["collect/switches"] >= 1 and row["collect/expert_actions"] >= row["collect/switches"]
    assert row["collect/score_max"] > 1.0 and row["collect/novice_fraction"] < 1.0
    assert row["data/size"] == row["collect/labels"] == row["collect/expert_actions"]  # no demonstrations
    with pytest.raises(ValueError, match="radius = -1; allowed: radius >= 0"):
        SweepConfig(name="far", env="nav2d", algorithms=("far",), params={"far": {"radius": -1.0}})


def test_groups_on_threads_give_the_results_of_groups_one_by_one(tmp_path, monkeypatch):
    """Two groups compiled and run on two threads store what one thread stores, bit for bit, and every
    group reports its compilation before its iterations."""
    config = dataclasses.replace(SMALL, algorithms=("distance", "bc"), seeds=(0,))
    frames, events = [], []
    for workers in ("1", "2"):
        monkeypatch.setenv("TUBEDAGGER_GROUP_WORKERS", workers)
        events.clear()
        store = run_sweep(config, tmp_path / workers, progress=lambda event, info: events.append((event, info)))
        frames.append(comparable(load_results(store.root)).drop(columns=["config_json"]))
    pd.testing.assert_frame_equal(frames[0], frames[1], check_exact=True)
    for label in ("distance", "bc"):
        kinds = [event for event, info in events if info.get("label") == label]
        assert "group" in kinds and kinds.index("group") < kinds.index("iteration"), kinds
        assert all(kind != "compile" for kind in kinds[kinds.index("group"):])  # compile events come before


def test_group_workers_refuses_a_bad_count(monkeypatch):
    from tubedagger.experiments.group_runner import group_workers

    monkeypatch.setenv("TUBEDAGGER_GROUP_WORKERS", "two")
    with pytest.raises(ValueError, match="TUBEDAGGER_GROUP_WORKERS = 'two'; allowed: a whole number >= 1"):
        group_workers(3)
    monkeypatch.setenv("TUBEDAGGER_GROUP_WORKERS", "8")
    assert group_workers(3) == 3


def test_a_group_without_a_tube_runs_while_the_tubes_are_built(tmp_path, monkeypatch):
    """On two cores the tube build holds one and the groups that need no tube compile and run on the other,
    one at a time: the tube build here waits until one has compiled (it would wait for ever if the groups
    started after the tubes). The tube's group waits for its tube, and says so."""
    import threading

    from tubedagger.experiments import sweep

    monkeypatch.setenv("TUBEDAGGER_GROUP_WORKERS", "2")
    config = dataclasses.replace(SMALL, algorithms=("tube", "bc", "dagger"), seeds=(0,),
                                 thresholds={"tube": ((0.5, 0.8),)})
    compiled, reported_wait, lock = threading.Event(), threading.Event(), threading.Lock()
    state = {"busy": 0, "finished": 0, "building": False, "most_busy_while_building": 0}
    real_compile, real_run, real_tube = sweep.compile_group, sweep.run_group, sweep._tube_for

    def compile_group(config, cells, tube, **kwargs):
        assert (tube is None) == (cells[0].algorithm != "tube")  # the tube's group gets its tube
        with lock:
            state["busy"] += 1
            if state["building"]:
                state["most_busy_while_building"] = max(state["most_busy_while_building"], state["busy"])
        program = real_compile(config, cells, tube, **kwargs)
        if tube is None:
            compiled.set()
        return program

    def run_group(*args, **kwargs):
        rows = real_run(*args, **kwargs)
        with lock:
            state["busy"] -= 1
            state["finished"] += 1
        return rows

    def tube_for(*args, **kwargs):
        with lock:
            assert state["finished"] == 0, "a group finished before the tube build began"
            state["building"] = True
        assert compiled.wait(timeout=120), "no group compiled while the tube was being built"
        assert reported_wait.wait(timeout=30), "no progress event said that the tube's group waits for its tube"
        try:
            return real_tube(*args, **kwargs)
        finally:
            state["building"] = False

    monkeypatch.setattr(sweep, "compile_group", compile_group)
    monkeypatch.setattr(sweep, "run_group", run_group)
    monkeypatch.setattr(sweep, "_tube_for", tube_for)
    events = []

    def progress(event, info):
        events.append((event, dict(info)))
        if event == "compile" and info["label"] == "tube-obs" and info["waiting"] == "tube":
            assert info["elapsed"] is None
            reported_wait.set()

    seen = []
    store = run_sweep(config, tmp_path / "run", progress=progress,
                      beside=lambda folder: seen.append(sorted(p.name for p in (folder / "tubes").glob("*.npz"))))
    assert len(load_results(store.root).cell_id.unique()) == 3
    assert state["most_busy_while_building"] == 1  # the tube build kept its core
    assert seen == [["obs.npz"]]  # called once, with the placed run folder and its tube
    assert [info["state"] for event, info in events if event == "task"] == ["running", "done"]


def test_an_error_beside_the_groups_ends_the_sweep_after_its_cells_are_stored(tmp_path):
    config = dataclasses.replace(SMALL, algorithms=("bc",), seeds=(0,), thresholds={})

    def beside(folder):
        raise RuntimeError(f"diagnosis of {folder.name} failed")

    with pytest.raises(RuntimeError, match="diagnosis of run failed"):
        run_sweep(config, tmp_path / "run", beside=beside)
    assert len(load_results(tmp_path / "run").cell_id.unique()) == 1
