"""A cell's aggregated dataset out of its run folder: a Parquet table, or a Minari dataset.

    data = cell_dataset("runs/x", "tube-obs_b0.5-0.8")      # every seed's rows (a pandas frame) and metadata
    export_parquet("runs/x", "tube-obs_b0.5-0.8", "tube.parquet")
    export_minari("runs/x", "tube-obs_b0.5-0.8", "nav2d-tube-v0", root="datasets")

A cell is named as `report` and `certify-run --cell` name it: its label
without the seed ('tube-obs_b0.5-0.8', 'dagger') takes every seed of it,
the label itself ('dagger_seed1') one seed. Its rows are those of
RUN_DIR/datasets/<cell_id>.npz (`experiments.datasets`), which every cell
stored since datasets were kept has.

The table, one row per label, in the order the run added them (seed, then
iteration, episode, step):

    seed          int32  the cell's seed
    iteration     int32  0: the expert demonstrations that seeded the dataset; i + 1: collected in the loop's
                         iteration i (the results' `iteration` column)
    episode       int32  the episode within its iteration
    step          int32  the step t within its episode
    expert_acted  bool   the expert acted at the step (False: the novice acted and the expert was only asked
                         for the label, as DAgger labels every state)
    holdout       bool   kept out of the novice's training (LazyDAgger's and SafeDAgger's classifier data)
    reward        float32 the env's reward of the step (NaN: unknown, recorded demonstrations without rewards)
    obs_0 ... obs_{m-1}        float32 the state s_t
    action_0 ... action_{a-1}  float32 the expert's label π*(s_t), in the env's action units

One scalar column per observation and action entry: `frame[[f"obs_{i}" for
i in range(m)]].to_numpy()` is the (n, m) matrix. Its Parquet schema
metadata `tubedagger.dataset` (JSON, `DATASET_KEY`) holds the env, the cell,
its algorithm and parameters, the run's config, and each seed's cell id,
row count, dropped labels and provenance (the command, revision and machine
that computed it).

A Minari dataset (`export_minari`) holds the same rows: observations the
states, actions the expert's labels, rewards the steps' rewards, and in
`infos` (one entry per observation) seed, iteration, episode, step,
expert_acted and holdout. A Minari episode is a run of consecutive labelled
steps of one loop episode: a gate that labels only where the expert acted
leaves gaps, and each gap starts a new Minari episode. The state after an
episode's last labelled step is not in the dataset: its final observation
repeats the last one, and the episode ends truncated (never terminated).
The metadata's `tubedagger` entry is the Parquet metadata; a host run's
Gymnasium env is its `env_spec` where Gymnasium can build it, a compiled
(Brax) env has none and is named there only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from tubedagger.experiments.cells import find_cells
from tubedagger.experiments.datasets import dataset_path, read_dataset
from tubedagger.experiments.store import ResultsStore
from tubedagger.io_utils import (atomic_directory, atomic_output, check_output, file_header, new_staging,
                                 staging_done)

DATASET_KEY = b"tubedagger.dataset"
"""The Parquet schema metadata key of an exported table's metadata (JSON)."""
FORMAT = "tubedagger-dataset-export"
FORMAT_VERSION = 1
INFO_COLUMNS = ("seed", "iteration", "episode", "step", "expert_acted", "holdout")
"""The columns a Minari export keeps in `infos`."""


@dataclasses.dataclass(frozen=True)
class CellDataset:
    """A cell's aggregated dataset, every seed's rows in one table (the module docstring's layout)."""

    name: str
    """The cell as it was asked for."""
    frame: pd.DataFrame
    meta: dict
    """What the Parquet metadata holds: env, cell, algorithm, params, config, seeds (each seed's cell id,
    rows, dropped labels, provenance), obs_size, action_size, action_low, action_high."""

    def columns(self, prefix: str) -> list[str]:
        """The obs_* or action_* columns, in order."""
        size = self.meta["obs_size" if prefix == "obs" else "action_size"]
        return [f"{prefix}_{i}" for i in range(size)]


def cell_dataset(run_dir: str | Path, cell: str) -> CellDataset:
    """The aggregated dataset of `cell` (a label, or a label without its seed: every seed) in RUN_DIR.

    ValueError (one line) for a folder that is not a run folder, an unknown cell (naming the known ones), or
    a cell stored before datasets were kept (re-running it records one).
    """
    run_dir = Path(run_dir)
    store = ResultsStore(run_dir)  # StoreError (a ValueError) for a folder that is not a run folder
    found = find_cells(store.cell_table(), cell)
    frames, seeds, config = [], {}, None
    for row in found.itertuples(index=False):
        data = read_dataset(run_dir, row.cell_id)
        if data is None:
            raise ValueError(f"cell {row.label} was stored before runs kept their datasets "
                             f"({dataset_path(run_dir, row.cell_id)} is missing); re-running the cell records "
                             f"it: move {store.results / (row.cell_id + '.parquet')} away and run the same "
                             "command (sweep, demo or host-run) on this folder again")
        frames.append(_frame(int(row.seed), data))
        record = json.loads(row.config_json)
        config = config or {k: v for k, v in record.items() if k != "cell"}
        seeds[str(int(row.seed))] = {"cell_id": row.cell_id, "label": row.label, "rows": data["meta"]["rows"],
                                     "dropped": data["meta"]["dropped"], "cell": record.get("cell"),
                                     "provenance": store.provenance(row.cell_id)}
    first = found.iloc[0]
    meta = {**file_header(FORMAT, FORMAT_VERSION), "env": str(first["env"]), "cell": cell,
            "sweep": str(first.get("sweep", "")), "algorithm": str(first["algorithm"]),
            "algorithm_label": _algorithm_label(str(first["algorithm"])), "variant": str(first.get("variant", "")),
            "setting": str(first.get("setting", "")), "driver": "host" if "host" in config else "compiled",
            "obs_size": int(data["obs"].shape[1]), "action_size": int(data["action"].shape[1]),
            "action_low": data["meta"]["action_low"], "action_high": data["meta"]["action_high"],
            "action_units": "env", "config": config, "seeds": seeds}
    return CellDataset(name=cell, frame=pd.concat(frames, ignore_index=True), meta=meta)


def _frame(seed: int, data: dict) -> pd.DataFrame:
    """One seed's rows as the table's columns (labels from the loop's [-1, 1] units to the env's)."""
    n = len(data["action"])
    low, high = (np.asarray(data["meta"][key], np.float64) for key in ("action_low", "action_high"))
    action = data["action"]
    if not (np.all(low == -1.0) and np.all(high == 1.0)):  # a host env's box: the map `host.spaces` applies
        action = ((low + high) / 2 + np.clip(action, -1.0, 1.0) * (high - low) / 2).astype(np.float32)
    columns = {"seed": np.full(n, seed, np.int32), **{name: data[name] for name in INFO_COLUMNS[1:]},
               "reward": data["reward"].astype(np.float32)}
    columns.update({f"obs_{i}": data["obs"][:, i] for i in range(data["obs"].shape[1])})
    columns.update({f"action_{i}": action[:, i] for i in range(action.shape[1])})
    return pd.DataFrame(columns)


def _algorithm_label(algorithm: str) -> str:
    from tubedagger.loop import ALGORITHMS

    entry = ALGORITHMS.get(algorithm)  # a gate a test registered is gone in another process
    return entry.label if entry is not None else algorithm


def default_parquet_path(run_dir: str | Path, cell: str) -> Path:
    """<run folder's name>-<cell>.parquet in the working folder."""
    return Path(f"{Path(run_dir).resolve().name}-{cell}.parquet")


def export_parquet(run_dir: str | Path, cell: str, out: str | Path | None = None, *,
                   overwrite: bool = False) -> tuple[Path, CellDataset]:
    """Write the cell's dataset as one Parquet file (`default_parquet_path` unless `out`), atomically; an
    existing file is refused unless `overwrite`. Returns (the file, the dataset)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = check_output(default_parquet_path(run_dir, cell) if out is None else out, kind="file",
                       overwrite=overwrite, what="--out")
    data = cell_dataset(run_dir, cell)
    table = pa.Table.from_pandas(data.frame, preserve_index=False)
    metadata = {**(table.schema.metadata or {}), DATASET_KEY: json.dumps(data.meta, default=str)}
    with atomic_output(out, overwrite=overwrite, parents=False) as tmp:
        pq.write_table(table.replace_schema_metadata(metadata), tmp)
    return out, data


def read_parquet_meta(path: str | Path) -> dict:
    """The metadata of an exported table (`DATASET_KEY`)."""
    import pyarrow.parquet as pq

    return json.loads(pq.read_schema(path).metadata[DATASET_KEY])


# -- Minari ----------------------------------------------------------------------------------------------------

MINARI_DESCRIPTION = (
    "The aggregated dataset of an interactive-imitation run (tubedagger, cell {cell}: {algorithm} on {env}, "
    "seeds {seeds}): observations are the states s_t the loop labelled, actions the expert's labels pi*(s_t) in "
    "the env's action units (where infos/expert_acted is false the novice acted and its action was executed), "
    "rewards the env's rewards of those steps (NaN where unknown). infos hold seed, iteration (0: the expert "
    "demonstrations that seeded the dataset; i + 1: collected in the loop's iteration i), episode, step and "
    "holdout. An episode is a run of consecutive labelled steps of one loop episode; its final observation "
    "repeats the last one (the next state was not labelled) and it ends truncated.")


def minari_episodes(data: CellDataset) -> list:
    """The dataset as Minari `EpisodeBuffer`s: each a run of consecutive labelled steps of one (seed, iteration,
    episode), L steps: observations (L + 1, m) (the last repeated), actions (L, a), rewards (L,), terminations
    (L,) False, truncations (L,) True at the end, infos {INFO_COLUMNS: (L + 1,)} (the last repeated)."""
    from minari.data_collector import EpisodeBuffer

    frame = data.frame
    obs = frame[data.columns("obs")].to_numpy(np.float32)
    actions = frame[data.columns("action")].to_numpy(np.float32)
    ids = frame[["seed", "iteration", "episode"]].to_numpy()
    step = frame["step"].to_numpy()
    starts = np.flatnonzero(np.r_[True, (ids[1:] != ids[:-1]).any(axis=1) | (step[1:] != step[:-1] + 1)])
    ends = np.r_[starts[1:], len(frame)]
    episodes = []
    for index, (a, b) in enumerate(zip(starts, ends)):
        rows = np.r_[np.arange(a, b), b - 1]  # one entry per observation, the final one repeating the last
        length = b - a
        episodes.append(EpisodeBuffer(
            id=index, observations=obs[rows], actions=actions[a:b],
            rewards=frame["reward"].to_numpy(np.float32)[a:b], terminations=np.zeros(length, bool),
            truncations=np.arange(length) == length - 1,
            infos={name: frame[name].to_numpy()[rows] for name in INFO_COLUMNS}))
    return episodes


def _minari():
    try:
        import minari
    except ImportError:
        raise ValueError("--minari needs Minari: pip install -e \".[minari]\"") from None
    return minari


@contextlib.contextmanager
def _minari_root(root: Path):
    """Minari's dataset root (MINARI_DATASETS_PATH, which it reads at every call) set to `root` meanwhile."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def default_minari_root() -> Path:
    """Minari's own dataset root: $MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    from minari.storage.datasets_root_dir import get_dataset_path

    return Path(get_dataset_path())


def _gym_env(data: CellDataset):
    """A host run's Gymnasium env, built as the run built it (its id and kwargs), for the dataset's env_spec;
    None for a compiled run's env (no Gymnasium env) or one Gymnasium cannot build here."""
    if data.meta["driver"] != "host":
        return None
    host = data.meta["config"]["host"]
    try:
        import importlib

        import gymnasium

        module, _, name = str(host["env_id"]).rpartition(":")
        if module:
            importlib.import_module(module)  # the module that registers the id ('module:Id', as host-run takes it)
        return gymnasium.make(name, **host.get("env_kwargs", {}))
    except Exception:  # any failure (a module not importable here, MuJoCo missing): the id stays in metadata
        return None


def export_minari(run_dir: str | Path, cell: str, name: str, *, root: str | Path | None = None,
                  overwrite: bool = False) -> tuple[Path, CellDataset]:
    """Write the cell's dataset as the Minari dataset `name` ('(namespace/)name-v<version>') under `root`
    (default: Minari's own, `default_minari_root`); an existing dataset of that name is refused unless
    `overwrite`. Built under a hidden staging folder beside it and moved into place once whole. Returns
    (the dataset's folder, the dataset); `minari.load_dataset(name)` with MINARI_DATASETS_PATH = root reads it.
    """
    import gymnasium

    minari = _minari()
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import create_namespace, list_local_namespaces

    try:
        namespace = parse_dataset_id(name)[0]
    except ValueError as error:
        raise ValueError(f"--minari {name!r}: {error}") from None
    root = default_minari_root() if root is None else check_output(root, kind="folder", overwrite=True,
                                                                    what="--minari-root")
    # Absolute: Minari joins MINARI_DATASETS_PATH with paths it derives from it, so a relative root doubles.
    root = Path(root).absolute()
    target = check_output(root / name, kind="folder", overwrite=overwrite, parents=True,
                          what="Minari dataset")
    data = cell_dataset(run_dir, cell)
    low, high = (np.asarray(data.meta[key], np.float32) for key in ("action_low", "action_high"))
    spaces = {"observation_space": gymnasium.spaces.Box(-np.inf, np.inf, (data.meta["obs_size"],), np.float32),
              "action_space": gymnasium.spaces.Box(low, high, (data.meta["action_size"],), np.float32)}
    env = _gym_env(data)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = new_staging(target, ".tmp", folder=True)
    try:
        with _minari_root(staging), warnings.catch_warnings():
            # Minari warns for each of author, author_email, code_permalink and eval_env left out.
            warnings.filterwarnings("ignore", category=UserWarning, module=r"minari(\.|$)")
            dataset = minari.create_dataset_from_buffers(
                name, minari_episodes(data), env=env, algorithm_name=f"tubedagger {data.meta['algorithm_label']}",
                description=MINARI_DESCRIPTION.format(cell=cell, algorithm=data.meta["algorithm_label"],
                                                      env=data.meta["env"], seeds=", ".join(data.meta["seeds"])),
                **spaces)
            dataset.storage.update_metadata({"tubedagger": json.loads(json.dumps(data.meta, default=str))})
        if namespace is not None:
            with _minari_root(root):
                if namespace not in list_local_namespaces():
                    create_namespace(namespace)
        with atomic_directory(target, overwrite=overwrite) as tmp:
            os.replace(staging / name, tmp)  # onto the empty staging folder: the dataset becomes it
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        staging_done(staging)
        if env is not None:
            env.close()
    return target, data
