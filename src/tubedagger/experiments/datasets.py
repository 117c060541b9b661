"""Each cell's aggregated dataset in its run folder: what the expert labelled, kept beside the cell's rows.

    record = dataset_record(buffer, action_low=-1.0, action_high=1.0)   # a run's final D (`loop.buffer.Buffer`)
    write_dataset(run_dir, cell_id, record)                             # RUN_DIR/datasets/<cell_id>.npz
    read_dataset(run_dir, cell_id)                                      # the record, or None when none was kept
    load_dataset_file(path)                                             # any such file, checked (DatasetError)

`experiments.cells.store_cell` writes a cell's dataset before its rows, so
every cell stored since datasets were kept has one (a cell stored before has
none: `tubedagger export` says so). The file is written to a temporary name,
flushed and renamed (`io_utils.atomic_output`); a cell computed again (a
resumed sweep recomputes a partly stored group) replaces it with the same
rows.

Layout of RUN_DIR/datasets/<cell_id>.npz (compressed numpy, no pickles),
n = the rows in use (the buffer's `size`; rows past it are never written):

    meta_json     {"format": "tubedagger-dataset", "format_version": 1, "package_version", "cell_id",
                   "rows": n, "dropped": labels that did not fit the buffer, "action_low", "action_high":
                   (action_size,) the env's action box, which the labels' [-1, 1] units map onto}
    obs           (n, obs_size) float32 the states s_t
    action        (n, action_size) float32 the expert's labels π*(s_t), in the loop's [-1, 1] units
    holdout       (n,) bool kept out of the novice's training (the doubt classifier's)
    expert_acted  (n,) bool the expert acted at the step (False: the novice acted, the label was asked)
    iteration     (n,) int32 0 for the demonstrations, i + 1 for the labels of the loop's iteration i
    episode       (n,) int32 the episode within its iteration
    step          (n,) int32 the step within its episode
    reward        (n,) float32 the env's reward of the step (NaN: unknown)

On nav2d (4 observations, 2 actions) a row takes 42 bytes before
compression: a demo cell's ~10^4 rows are a few hundred kB.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tubedagger.io_utils import atomic_output, check_file_header, file_header, read_npz

DATASETS = "datasets"
"""RUN_DIR/datasets/<cell_id>.npz: the cells' aggregated datasets."""
FORMAT = "tubedagger-dataset"
FORMAT_VERSION = 1
ROW_FIELDS = ("obs", "action", "holdout", "expert_acted", "iteration", "episode", "step", "reward")
"""The arrays of a dataset file, one row per label (see the module docstring)."""


class DatasetError(ValueError):
    """A dataset file that is unreadable or not one of this format."""


def dataset_path(run_dir: str | Path, cell_id: str) -> Path:
    return Path(run_dir) / DATASETS / f"{cell_id}.npz"


def dataset_record(buffer, *, action_low, action_high) -> dict:
    """What `write_dataset` stores of one run's final dataset: a `loop.buffer.Buffer` (one run's, not batched),
    and the env's action box (scalars or (action_size,)) that the labels' [-1, 1] units map onto."""
    from tubedagger.loop.buffer import buffer_rows

    rows = buffer_rows(buffer)
    size = rows["action"].shape[1]
    low, high = (np.broadcast_to(np.asarray(v, np.float64), (size,)) for v in (action_low, action_high))
    return {**{name: rows[name] for name in ROW_FIELDS}, "dropped": int(rows["dropped"]),
            "action_low": low.tolist(), "action_high": high.tolist()}


def write_dataset(run_dir: str | Path, cell_id: str, record: dict) -> Path:
    """Store a cell's dataset (`dataset_record`) atomically at RUN_DIR/datasets/<cell_id>.npz, replacing one a
    killed run left (the same cell computes the same rows)."""
    path = dataset_path(run_dir, cell_id)
    meta = {**file_header(FORMAT, FORMAT_VERSION), "cell_id": cell_id, "rows": int(len(record["action"])),
            "dropped": int(record["dropped"]), "action_low": list(record["action_low"]),
            "action_high": list(record["action_high"])}
    with atomic_output(path, overwrite=True) as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, meta_json=np.array(json.dumps(meta)),
                                **{name: np.asarray(record[name]) for name in ROW_FIELDS})
    return path


def read_dataset(run_dir: str | Path, cell_id: str) -> dict | None:
    """The cell's stored dataset (`load_dataset_file`), or None when the cell has none (stored before datasets
    were kept)."""
    path = dataset_path(run_dir, cell_id)
    return load_dataset_file(path) if path.is_file() else None


KINDS = {"obs": "f", "action": "f", "reward": "f", "holdout": "b", "expert_acted": "b", "iteration": "i",
         "episode": "i", "step": "i"}
"""The numpy dtype kind of each array of a dataset file."""


def load_dataset_file(path: str | Path) -> dict:
    """A dataset file's {"meta": meta_json, and each of `ROW_FIELDS`}; DatasetError (one line, naming the file)
    for one that is damaged, of another format, or whose arrays do not fit together."""
    path = Path(path)
    again = "move it away and run the cell again"
    data = read_npz(path, error=DatasetError, what="tubedagger dataset")
    raw = data.get("meta_json")
    try:
        meta = json.loads(str(raw)) if raw is not None and raw.shape == () and raw.dtype.kind == "U" else None
    except json.JSONDecodeError:
        meta = None
    check_file_header(meta, where=path, format_name=FORMAT, versions=(FORMAT_VERSION,), error=DatasetError)
    missing = [name for name in ROW_FIELDS if name not in data]
    if missing:
        raise DatasetError(f"{path} has no {', '.join(missing)}; {again}")
    for name, kind in KINDS.items():
        if data[name].dtype.kind != kind or data[name].ndim != (2 if name in ("obs", "action") else 1):
            raise DatasetError(f"{path}: {name} has dtype {data[name].dtype} and shape {data[name].shape}; {again}")
    rows, said = {len(data[name]) for name in ROW_FIELDS}, meta.get("rows")
    size = data["action"].shape[1]
    bounds = [meta.get(key) for key in ("action_low", "action_high")]
    if (not isinstance(said, int) or rows != {said}
            or not all(isinstance(b, list) and len(b) == size for b in bounds)):
        raise DatasetError(f"{path}: its arrays hold {sorted(rows)} rows of {size} actions, its header says "
                           f"{meta.get('rows')!r} rows and the action box {bounds!r}; {again}")
    try:
        low, high = (np.asarray(b, np.float64) for b in bounds)
    except (TypeError, ValueError):
        low = high = np.zeros(0)
    if low.shape != (size,) or not np.all(np.isfinite(low) & np.isfinite(high) & (low < high)):
        raise DatasetError(f"{path}: the action box {bounds!r} is not finite numbers with low < high; {again}")
    return {"meta": meta, **{name: data[name] for name in ROW_FIELDS}}
