"""The dataset out: every cell keeps its aggregated dataset, and `tubedagger export` writes it as Parquet and as a
Minari dataset that reads back and teaches a novice; from a sweep (compiled) and from a host run."""

import shutil

import numpy as np
import pandas as pd
import pytest

from tubedagger.cli import main
from tubedagger.experiments import SweepConfig, TubeSettings, run_sweep
from tubedagger.experiments.dataset_export import read_parquet_meta
from tubedagger.experiments.datasets import DATASETS, dataset_path, read_dataset
from tubedagger.experiments.store import ResultsStore

HORIZON = 60
# Two groups (two compiled programs), two seeds: the distance oracle labels only where the expert acted, DAgger
# labels every visited state, acting with probability β_i (1, then 0.5, then 0: the novice acts more and more).
SWEEP = SweepConfig(name="export", env="nav2d", seeds=(0, 1), algorithms=("distance", "dagger"),
                    tube=TubeSettings(bound="order", batch_size=64),
                    loop={"iterations": 3, "episode_length": HORIZON, "eval_episodes": 2, "train_steps": 30,
                          "expert_episodes": 2, "collect_episodes": 2})


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run"
    run_sweep(SWEEP, path)
    return path


def test_every_cell_keeps_its_dataset_and_it_adds_up_to_the_runs_counts(sweep_dir):
    """The rows are the run's labels: the demonstrations' expert calls, then each active iteration's labels, of
    which the expert acted exactly at collect/expert_actions; nothing dropped, nothing from masked iterations."""
    store = ResultsStore(sweep_dir)
    table = store.cell_table()
    assert len(table) == 4 and sorted(p.name for p in (sweep_dir / DATASETS).iterdir()) == sorted(
        f"{cell_id}.npz" for cell_id in table["cell_id"])
    for cell_id, algorithm in zip(table["cell_id"], table["algorithm"]):
        rows = store.read_cell(cell_id)
        active = rows[rows["iteration/active"] > 0]
        data = read_dataset(sweep_dir, cell_id)
        n = len(data["action"])
        assert n == int(active["data/size"].iloc[-1]) and data["meta"]["dropped"] == 0
        assert data["obs"].dtype == np.float32 and data["obs"].shape == (n, 4) and data["iteration"].dtype == np.int32
        demos = data["iteration"] == 0
        assert demos.sum() == int(rows["run/demo_queries"].iloc[0]) > 0 and data["expert_acted"][demos].all()
        assert set(data["iteration"]) <= set(range(len(active) + 1))  # no labels from a masked iteration
        for i, metrics in active.iterrows():
            collected = data["iteration"] == int(metrics["iteration"]) + 1
            assert collected.sum() == int(metrics["collect/labels"])
            assert (collected & data["expert_acted"]).sum() == int(metrics["collect/expert_actions"])
            assert (data["episode"][collected] < 2).all() and (data["step"][collected] < HORIZON).all()
        if algorithm == "dagger":  # every visited state: consecutive steps from 0 in each episode
            assert int(active["collect/labels"].sum()) == int(active["collect/steps"].sum())
            assert not data["expert_acted"].all()  # the novice acted, the expert labelled
            for key in {(i, e) for i, e in zip(data["iteration"], data["episode"])}:
                steps = data["step"][(data["iteration"] == key[0]) & (data["episode"] == key[1])]
                np.testing.assert_array_equal(steps, np.arange(len(steps)))
        else:
            assert data["expert_acted"].all()
        # float32 observations and actions, int32 ids, compressed: well under the 42 bytes a row takes raw.
        assert dataset_path(sweep_dir, cell_id).stat().st_size < 42 * n + 4096


def test_export_parquet_and_minari_read_back_and_a_novice_learns_from_them(sweep_dir, tmp_path, capsys, monkeypatch):
    import minari

    table = ResultsStore(sweep_dir).cell_table()
    sizes = {row.label: len(read_dataset(sweep_dir, row.cell_id)["action"]) for row in table.itertuples()}
    out = tmp_path / "dagger.parquet"
    code, text, err = run(capsys, "export", sweep_dir, "--cell", "dagger", "--out", out)
    assert code == 0 and f"to {out}" in text, err
    frame = pd.read_parquet(out)
    assert len(frame) == sizes["dagger_seed0"] + sizes["dagger_seed1"] and set(frame["seed"]) == {0, 1}
    assert list(frame.columns[:7]) == ["seed", "iteration", "episode", "step", "expert_acted", "holdout", "reward"]
    assert frame["expert_acted"].dtype == bool and frame["obs_3"].dtype == np.float32
    meta = read_parquet_meta(out)
    assert meta["env"] == "nav2d" and meta["algorithm"] == "dagger" and meta["cell"] == "dagger"
    assert meta["config"]["sweep"]["name"] == "export" and set(meta["seeds"]) == {"0", "1"}
    assert {"command", "revision", "machine"} <= set(meta["seeds"]["0"]["provenance"])
    code, _, err = run(capsys, "export", sweep_dir, "--cell", "dagger", "--out", out)
    assert code == 2 and "already exists; pass --overwrite" in err
    code, _, _ = run(capsys, "export", sweep_dir, "--cell", "distance_seed1", "--out", tmp_path / "one.parquet")
    assert code == 0 and len(pd.read_parquet(tmp_path / "one.parquet")) == sizes["distance_seed1"]

    root = tmp_path / "minari"
    argv = ["export", sweep_dir, "--cell", "dagger", "--minari", "tubedagger/nav2d-dagger-v0", "--minari-root", root]
    code, text, err = run(capsys, *argv)
    assert code == 0 and "nav2d-dagger-v0" in text, err
    assert not (tmp_path / f"{sweep_dir.name}-dagger.parquet").exists()  # --minari alone: no Parquet file
    code, _, err = run(capsys, *argv)
    assert code == 2 and "already exists; pass --overwrite" in err
    assert run(capsys, *argv, "--overwrite")[0] == 0
    assert not [p for p in (root / "tubedagger").iterdir() if p.name.startswith(".")]  # no staging left
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    dataset = minari.load_dataset("tubedagger/nav2d-dagger-v0")
    assert dataset.total_steps == len(frame)
    assert dataset.storage.metadata["tubedagger"]["env"] == "nav2d"
    episodes = list(dataset.iterate_episodes())
    acted = np.concatenate([e.infos["expert_acted"][:-1] for e in episodes])
    assert acted.sum() == frame["expert_acted"].sum() and not acted.all()
    obs = np.concatenate([e.observations[:-1] for e in episodes])
    labels = np.concatenate([e.actions for e in episodes])
    np.testing.assert_array_equal(obs, frame[[f"obs_{i}" for i in range(4)]].to_numpy())
    assert all(e.truncations[-1] and not e.terminations.any() for e in episodes)
    _behaviour_cloning_learns(obs, labels)


def _behaviour_cloning_learns(obs: np.ndarray, labels: np.ndarray) -> None:
    """A small MLP fitted to (obs, labels) by Adam predicts the labels far better than their mean does."""
    import jax
    import jax.numpy as jnp
    import optax

    x = (obs - obs.mean(0)) / (obs.std(0) + 1e-6)
    sizes = [x.shape[1], 64, labels.shape[1]]
    keys = jax.random.split(jax.random.PRNGKey(0), len(sizes) - 1)
    params = [(jax.random.normal(k, (a, b)) / np.sqrt(a), jnp.zeros(b)) for k, a, b in zip(keys, sizes, sizes[1:])]

    def loss(params):
        h = jnp.asarray(x)
        for w, b in params[:-1]:
            h = jnp.tanh(h @ w + b)
        w, b = params[-1]
        return jnp.mean((h @ w + b - labels) ** 2)

    optimizer = optax.adam(1e-2)
    state = optimizer.init(params)

    @jax.jit
    def step(params, state):
        value, grads = jax.value_and_grad(loss)(params)
        updates, state = optimizer.update(grads, state)
        return optax.apply_updates(params, updates), state, value

    first = float(loss(params))
    for _ in range(300):
        params, state, _ = step(params, state)
    baseline = float(np.mean((labels - labels.mean(0)) ** 2))
    assert float(loss(params)) < 0.25 * baseline < first, (float(loss(params)), baseline, first)


def test_bad_input_is_one_clear_line(sweep_dir, tmp_path, capsys):
    code, _, err = run(capsys, "export", tmp_path, "--cell", "dagger")
    assert code == 2 and "not a tubedagger run folder" in err
    code, _, err = run(capsys, "export", sweep_dir, "--cell", "tube")
    assert code == 2 and "no cell 'tube'" in err and "allowed: dagger, distance" in err and len(err.splitlines()) == 1
    old = tmp_path / "old"  # a run folder of before datasets were kept
    shutil.copytree(sweep_dir, old)
    shutil.rmtree(old / DATASETS)
    code, _, err = run(capsys, "export", old, "--cell", "distance_seed0", "--out", tmp_path / "x.parquet")
    assert code == 2 and "was stored before runs kept their datasets" in err and "re-running the cell records it" in err
    assert not (tmp_path / "x.parquet").exists()
    code, _, err = run(capsys, "export", sweep_dir, "--cell", "dagger", "--minari", "no version", "--minari-root",
                       tmp_path / "m")
    assert code == 2 and "Malformed dataset ID" in err


def test_a_host_run_exports_its_labels_in_the_envs_units(tmp_path, capsys, monkeypatch):
    """The toy env's action box is (-2, 2): the exported labels are the expert's own answers, and the Minari
    dataset carries the Gymnasium env's spec."""
    import minari

    from tubedagger.host.toy import point_mass_expert

    out = tmp_path / "host"
    code, _, err = run(capsys, "host-run", "tubedagger.host.toy:PointMass-v0", out, "--expert",
                       "tubedagger.host.toy:point_mass_expert", "--algorithms", "dagger", "--iterations", "2",
                       "--eval-episodes", "2", "--expert-episodes", "1", "--train-steps", "20", "--no-report")
    assert code == 0, err
    rows = ResultsStore(out).read()
    monkeypatch.chdir(tmp_path)  # a relative --minari-root, as docs/dataset.md gives it
    code, _, err = run(capsys, "export", out, "--cell", "dagger", "--out", tmp_path / "host.parquet",
                       "--minari", "toy-dagger-v0", "--minari-root", "m")
    assert code == 0, err
    frame = pd.read_parquet(tmp_path / "host.parquet")
    assert len(frame) == int(rows["data/size"].iloc[-1]) and frame["iteration"].max() == 2
    expected = np.stack([point_mass_expert(o) for o in frame[["obs_0", "obs_1"]].to_numpy()])
    np.testing.assert_allclose(frame[["action_0"]].to_numpy(), expected, atol=1e-5)
    assert read_parquet_meta(tmp_path / "host.parquet")["driver"] == "host"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "m"))
    dataset = minari.load_dataset("toy-dagger-v0")
    assert dataset.total_steps == len(frame) and dataset.env_spec.id == "PointMass-v0"
    assert float(dataset.action_space.high[0]) == 2.0
