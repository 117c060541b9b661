"""A host run's progress on disk, so that a run the expert stopped resumes where it stopped.

One .npz per run (written atomically after the demonstrations, after every
chunk of episodes and after every iteration), holding:

    meta_json          {"format": "tubedagger-host-progress", "format_version": 2, "run_id": ..., "iteration": i,
                        "episodes_done": b, "streak": s}
    carry              uint8 msgpack of (novice state, gate state, dataset) at the start of iteration i
    trained            uint8 msgpack of (novice state, gate state, loss) after iteration i's training (if b > 0)
    episodes_<field>   the first b episodes of iteration i (`rollout.Episodes` fields)
    metrics_<name>     (i,) the metrics of the finished iterations 0..i-1

What the expert answered is never asked again: finished iterations and
episodes are kept; only the episode that was running when the expert
failed is run again.

Format 2 adds the dataset rows' origins (`loop.buffer.ROW_INFO`) to the
carry; a format 1 file still resumes, its rows' origins unknown
(`unknown_origins`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from flax import serialization

from tubedagger.io_utils import atomic_output, check_file_header, file_header, one_line, read_npz

FORMAT = "tubedagger-host-progress"
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)


class ProgressError(ValueError):
    """A progress file of another run, another version, or unreadable."""


def to_bytes(tree: Any) -> np.ndarray:
    """A pytree of arrays as a uint8 array (flax msgpack)."""
    return np.frombuffer(serialization.to_bytes(tree), np.uint8)


def from_bytes(template: Any, data: np.ndarray, *, version: int = FORMAT_VERSION, defaults: dict | None = None) -> Any:
    """The pytree stored by `to_bytes` in a file of format `version`, with the structure of `template`;
    `defaults` fills top-level keys of a dict that a file written before they existed lacks."""
    state = serialization.msgpack_restore(np.asarray(data, np.uint8).tobytes())
    if version == 1 and isinstance(state, dict) and isinstance(state.get("buffer"), dict):
        state = {**state, "buffer": unknown_origins(state["buffer"])}
    for key, value in (defaults or {}).items():
        if isinstance(state, dict):
            state.setdefault(key, serialization.to_state_dict(value))
    return serialization.from_state_dict(template, state)


def unknown_origins(buffer: dict) -> dict:
    """A dataset saved by format 1 (before each row recorded where it came from) with its rows' origins marked
    unknown: iteration, episode and step -1, reward NaN, expert_acted False."""
    capacity = len(buffer["holdout"])
    unknown = {"expert_acted": np.zeros(capacity, bool), "reward": np.full(capacity, np.nan, np.float32),
               **{name: np.full(capacity, -1, np.int32) for name in ("iteration", "episode", "step")}}
    return {**unknown, **buffer}


def save_progress(path: Path, *, run_id: str, iteration: int, streak: int, carry: Any,
                  metrics: list[dict[str, np.ndarray]], trained: Any | None = None,
                  episodes: dict[str, np.ndarray] | None = None, episodes_done: int = 0) -> None:
    """Write the progress file atomically (replacing the previous one of the same run)."""
    meta = {**file_header(FORMAT, FORMAT_VERSION), "run_id": run_id, "iteration": int(iteration),
            "episodes_done": int(episodes_done), "streak": int(streak)}
    arrays = {"meta_json": np.array(json.dumps(meta), dtype=np.str_), "carry": to_bytes(carry)}
    if trained is not None:
        arrays["trained"] = to_bytes(trained)
    for name, value in (episodes or {}).items():
        arrays[f"episodes_{name}"] = np.asarray(value)
    if metrics:
        for name in metrics[0]:
            arrays[f"metrics_{name}"] = np.stack([np.asarray(m[name]) for m in metrics])
    with atomic_output(path, overwrite=True) as tmp:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)


def load_progress(path: Path, *, run_id: str) -> dict | None:
    """The saved progress of run `run_id` ({"meta", "carry", "trained", "episodes", "metrics"}), or None when
    there is no file. ProgressError (one line) for a file of another run or format, or one that is damaged:
    cut short, with fields of the wrong type, or with fewer metric rows than finished iterations."""
    if not path.is_file():
        return None
    afresh = "move it away to start the run afresh"
    data = read_npz(path, error=ProgressError, what=f"host progress file ({afresh})")
    raw = data.get("meta_json")
    if raw is None or raw.shape != () or raw.dtype.kind != "U":
        raise ProgressError(f"cannot read the host progress file {path}: meta_json is missing or not one string; "
                            f"{afresh}")
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as error:
        raise ProgressError(f"cannot read the host progress file {path}: {one_line(error)}; {afresh}") from None
    check_file_header(meta, where=path, format_name=FORMAT, versions=READ_VERSIONS, error=ProgressError)
    if meta.get("run_id") != run_id:
        raise ProgressError(f"{path} holds the progress of run {meta.get('run_id')!r}, not of {run_id!r}")
    for key in ("iteration", "episodes_done", "streak"):
        if isinstance(meta.get(key), bool) or not isinstance(meta.get(key), int) or meta[key] < 0:
            raise ProgressError(f"{path}: {key} = {meta.get(key)!r} in meta_json; expected an int >= 0; {afresh}")
    for name in ["carry", "trained"]:
        if name in data and (data[name].dtype != np.uint8 or data[name].ndim != 1):
            raise ProgressError(f"{path}: {name} has dtype {data[name].dtype} and shape {data[name].shape}; "
                                f"expected bytes (uint8, 1-d); {afresh}")
    if "carry" not in data:
        raise ProgressError(f"{path} has no carry; {afresh}")
    names = [n[len("metrics_"):] for n in data if n.startswith("metrics_")]
    count = meta["iteration"]
    short = [n for n in names if data[f"metrics_{n}"].ndim == 0 or data[f"metrics_{n}"].shape[0] < count]
    if short or (count > 0 and not names):
        raise ProgressError(f"{path}: {count} finished iterations but the metrics {short or 'none'} hold fewer "
                            f"rows; {afresh}")
    metrics = [{n: data[f"metrics_{n}"][i] for n in names} for i in range(count)]
    return {"meta": meta, "carry": data["carry"], "trained": data.get("trained"),
            "episodes": {n[len("episodes_"):]: data[n] for n in data if n.startswith("episodes_")},
            "metrics": metrics}
