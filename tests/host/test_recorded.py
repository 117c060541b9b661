"""Tubes from recorded trajectories: the file layout and its errors, the bound on fresh trajectories, Minari."""

import warnings

import numpy as np
import pytest
import scipy.stats

from tubedagger.tube.gotube import CoverageWarning
from tubedagger.tube.io import load_tube, save_tube
from tubedagger.tube.recorded import (RecordedTubeConfig, RecordingsError, load_recordings, make_recordings,
                                      recorded_tube, save_recordings)


def linear_trajectories(rng, n, horizon=25):
    """(n, horizon, 2) i.i.d. trajectories of a noisy damped rotation from starts uniform in [-1, 1]^2."""
    a = 0.95 * np.array([[np.cos(0.2), -np.sin(0.2)], [np.sin(0.2), np.cos(0.2)]])
    x = rng.uniform(-1, 1, (n, 2))
    out = np.empty((n, horizon, 2))
    for t in range(horizon):
        out[:, t] = x
        x = x @ a.T + 0.02 * rng.standard_normal((n, 2))
    return out


def fraction_inside(tube, ys, joint=True):
    """Fresh trajectories ys (n, T, m): the fraction inside every slice (joint) or, per step, the smallest one."""
    center, metric, radius = (np.asarray(a, np.float64) for a in (tube.center, tube.metric, tube.radius))
    dist = np.linalg.norm(np.einsum("tij,ntj->nti", metric, ys - center), axis=-1)
    inside = dist <= radius
    return inside.all(axis=1).mean() if joint else inside.mean(axis=0).min()


@pytest.mark.parametrize("statement", ["joint", "per-step"])
def test_fresh_trajectories_from_the_recorded_distribution_lie_in_the_tube(statement):
    rng = np.random.default_rng(0)
    rec = make_recordings(obs=linear_trajectories(rng, 32 + 60))
    config = RecordedTubeConfig(statement=statement, gamma=0.2, mu=1.0)
    tube, meta = recorded_tube(rec, config)
    fresh = linear_trajectories(np.random.default_rng(1), 4000)
    covered = fraction_inside(tube, fresh, joint=statement == "joint")
    assert covered >= 1 - config.gamma, covered
    # Not vacuous: trajectories from a start distribution twice as wide leave the tube.
    wide = linear_trajectories(np.random.default_rng(2), 4000) * 2.0
    assert fraction_inside(tube, wide, joint=statement == "joint") < 1 - config.gamma
    assert meta["samples"] == 60 and meta["initial_set"] == "recorded" and meta["converged"]
    k = meta["order_rank"]  # the order statistic the claim needs, with its exact miss probability
    assert k < 60 and meta["order_miss"] <= 1e-3
    assert meta["order_miss"] == pytest.approx(scipy.stats.binom.sf(k - 1, 60, 0.8), rel=1e-9)
    assert meta["order_confidence"] == pytest.approx(1 - meta["order_miss"])
    assert "recorded start distribution" in meta["claim"] and "60 recorded episodes" in meta["claim"]


def test_a_joint_tube_is_wider_than_a_per_step_one_and_episodes_that_end_hold_their_last_state():
    rng = np.random.default_rng(3)
    ys = linear_trajectories(rng, 100)
    alive = np.ones(ys.shape[:2])
    alive[5, 10:] = 0.0  # episode 5 ended after 10 steps
    rec = make_recordings(obs=ys, alive=alive)
    joint, joint_meta = recorded_tube(rec, RecordedTubeConfig(statement="joint"))
    per_step, _ = recorded_tube(rec, RecordedTubeConfig(statement="per-step"))
    assert joint_meta["expert_calls"] == 100 * 25 - 15  # every recorded live step cost one call; episode 5 has 10
    assert np.all(np.asarray(joint.radius) >= np.asarray(per_step.radius) - 1e-6)
    held = rec.obs.copy()
    held[5, 10:] = held[5, 9]
    same, _ = recorded_tube(make_recordings(obs=held), RecordedTubeConfig(statement="joint"))
    np.testing.assert_allclose(np.asarray(same.radius), np.asarray(joint.radius), rtol=1e-6)


def test_too_few_episodes_warn_and_say_the_confidence_reached():
    rec = make_recordings(obs=linear_trajectories(np.random.default_rng(4), 32 + 10))
    with pytest.warns(CoverageWarning, match="10 counted episodes give confidence 0.8926"):
        _, meta = recorded_tube(rec)
    assert not meta["converged"]
    with pytest.raises(RecordingsError, match="needs more than probe = 32"):
        recorded_tube(make_recordings(obs=np.zeros((32, 5, 2))))


def test_recordings_round_trip_and_the_tube_file_is_the_usual_format(tmp_path, capsys):
    rng = np.random.default_rng(5)
    ys = linear_trajectories(rng, 80)
    rec = make_recordings(obs=ys, actions=ys[..., :1] * 0.5, action_low=[-1.0], action_high=[1.0],
                          rewards=np.ones(ys.shape[:2]), metadata={"env": "Toy-v0", "dt": 0.05})
    path = save_recordings(rec, tmp_path / "rec.npz")
    with pytest.raises(FileExistsError):
        save_recordings(rec, path)
    back = load_recordings(path)
    np.testing.assert_array_equal(back.obs, rec.obs)
    assert back.metadata["env"] == "Toy-v0" and back.returns().tolist() == [25.0] * 80
    tube, meta = recorded_tube(back, RecordedTubeConfig(with_action=True))
    assert tube.dim == 3 and float(tube.t[1]) == pytest.approx(0.05)
    save_tube(tube, tmp_path / "tube.npz", meta)
    loaded, loaded_meta = load_tube(tmp_path / "tube.npz", expect_dim=3)
    assert loaded_meta["statement"] == "joint" and loaded_meta["with_action"] is True
    from tubedagger.cli import main

    assert main(["tube", "show", str(tmp_path / "tube.npz")]) == 0
    assert "recorded start distribution" in capsys.readouterr().out
    assert main(["tube", "check", str(tmp_path / "tube.npz"), "--unsafe", "5,5,5,6,6,6"]) == 0


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("arrays, words", [
    (dict(alive=np.ones((4, 5))), r"no array 'obs' \(expected shape \(N, T, m\)\)"),
    (dict(obs=np.zeros((4, 5))), r"array 'obs' has shape \(4, 5\); expected \(N, T, m\)"),
    (dict(obs=np.zeros((4, 5, 2)), alive=np.ones((4, 6))), r"array 'alive' has shape \(4, 6\); expected \(N, T\) = \(4, 5\)"),
    (dict(obs=np.zeros((4, 5, 2)), alive=np.array([[1, 0, 1, 1, 1]] * 4)), "prefix of ones"),
    (dict(obs=np.zeros((4, 5, 2)), actions=np.zeros((4, 4, 1))), r"array 'actions' has shape \(4, 4, 1\)"),
    (dict(obs=np.zeros((4, 5, 2)), actions=np.zeros((4, 5, 1)), action_low=np.zeros(2), action_high=np.ones(2)),
     r"array 'action_low' has shape \(2,\); expected \(1,\)"),
    (dict(obs=np.full((4, 5, 2), np.nan)), "NaN or inf at live steps"),
    (dict(obs=np.zeros((4, 5, 2)), rewards=np.zeros(4)), r"array 'rewards' has shape \(4,\)"),
])
def test_missing_or_inconsistent_arrays_are_named_with_the_expected_shape(tmp_path, arrays, words):
    with pytest.raises(RecordingsError, match=words):
        load_recordings(_write(tmp_path / "bad.npz", **arrays))


def test_a_file_that_is_not_npz_is_refused(tmp_path):
    (tmp_path / "x.npz").write_text("not a zip")
    with pytest.raises(RecordingsError, match="cannot read"):
        load_recordings(tmp_path / "x.npz")
    with pytest.raises(RecordingsError, match="no recordings file"):
        load_recordings(tmp_path / "missing.npz")


def test_a_minari_dataset_made_here_reads_as_recordings(tmp_path, monkeypatch, toy_env):
    minari = pytest.importorskip("minari")
    from tubedagger.host.toy import point_mass_expert
    from tubedagger.tube.recorded import minari_recordings

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = minari.DataCollector(toy_env, data_format="arrow")  # pyarrow is ours; hdf5 would need h5py
    lengths = []
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        steps = 0
        while True:
            obs, _, terminated, truncated, _ = env.step(point_mass_expert(obs).astype(np.float32))
            steps += 1
            if terminated or truncated:
                break
        lengths.append(steps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env.create_dataset(dataset_id="tubedagger/pointmass-test-v0", algorithm_name="PD", author="tests",
                           author_email="tests@example.com", code_permalink="https://example.com",
                           eval_env=None)
    rec = minari_recordings("tubedagger/pointmass-test-v0")
    assert rec.obs.shape == (3, max(lengths), 2) and rec.actions.shape == (3, max(lengths), 1)
    assert rec.alive.sum(axis=1).tolist() == lengths
    np.testing.assert_allclose(rec.action_high, [2.0])
    with pytest.raises(ValueError, match="cannot be loaded"):
        minari_recordings("tubedagger/no-such-dataset-v0")
    from tubedagger.cli import main

    out = tmp_path / "tube.npz"  # 3 episodes, 1 counted: far from the 31 that confidence 1 - delta needs
    assert main(["host-tube", "minari:tubedagger/pointmass-test-v0", str(out), "--probe", "2"]) == 1
    assert not out.exists()


def test_a_minari_hdf5_dataset_gives_a_tube_and_the_demonstrations_of_a_host_run_by_its_id(tmp_path, monkeypatch,
                                                                                            toy_env, capsys):
    """Minari's own DataCollector writes the dataset in its hdf5 storage (h5py, the `minari` extra); the tube and
    the host run read it by id, as a user's `minari:ID` would."""
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from tubedagger.cli import main
    from tubedagger.host.toy import point_mass_expert

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    collector = minari.DataCollector(toy_env, data_format="hdf5")
    rng = np.random.default_rng(0)
    for seed in range(40):  # 4 probe + 36 counted episodes: confidence 1 - 0.8^36 > 1 - 1e-3
        obs, _ = collector.reset(seed=seed)
        while True:
            action = point_mass_expert(obs) + 0.1 * rng.standard_normal(1)
            obs, _, terminated, truncated, _ = collector.step(np.clip(action, -2, 2).astype(np.float32))
            if terminated or truncated:
                break
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dataset = collector.create_dataset(dataset_id="tubedagger/pointmass-hdf5-v0", algorithm_name="PD",
                                           author="tests", author_email="tests@example.com",
                                           code_permalink="https://example.com", eval_env=None)
    assert type(dataset.storage).__name__ == "HDF5Storage"
    tube = tmp_path / "tube.npz"
    assert main(["host-tube", "minari:tubedagger/pointmass-hdf5-v0", str(tube), "--probe", "4"]) == 0
    meta = load_tube(tube)[1]
    assert meta["samples"] == 36 and meta["converged"] and meta["source"] == "minari:tubedagger/pointmass-hdf5-v0"
    out = tmp_path / "run"
    code = main(["host-run", "tubedagger.host.toy:PointMass-v0", str(out), "--expert", "tubedagger.host.toy:point_mass_expert", "--algorithms",
                 "tube", "--tube", str(tube), "--demos", "minari:tubedagger/pointmass-hdf5-v0", "--iterations", "1",
                 "--eval-episodes", "1", "--train-steps", "20", "--no-report"])
    assert code == 0, capsys.readouterr().err
    import pandas as pd

    rows = pd.concat(pd.read_parquet(p) for p in (out / "results").glob("*.parquet"))
    assert (rows["run/demo_queries"] == 0).all()  # recorded demonstrations: paid when recorded, none in the run
    assert (rows["data/size"] > 40 * 25).all()  # the 40 recorded episodes seeded the dataset
