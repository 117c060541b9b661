"""Property-based fuzzing of every file reader (hypothesis): generated bad files end in a result or in the
reader's own one-line error, never in another exception or a hang.

Each reader gets a valid file of its kind, then generated damage: random bytes, truncations, flipped and
inserted bytes, and, for the .npz formats, rebuilt files whose arrays have another dtype or shape, a huge
declared shape, or NaN and inf, and whose metadata JSON has fields of the wrong type. A file the reader
accepts must pass the reader's own checks (it returns its result); anything else must be the reader's
error class (a ValueError, which the CLI prints as one line) with a one-line message. Inputs that once
broke a reader are kept as regression cases: the `@example`s, each saying what it broke.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

CASES = settings(max_examples=int(os.environ.get("TUBEDAGGER_FUZZ_EXAMPLES", "40")), deadline=5000, suppress_health_check=[HealthCheck.function_scoped_fixture],
                 derandomize=True, database=None)
"""Derandomized: the same cases on every run (a failure reproduces); deadline: the time bound per case, ms.
TUBEDAGGER_FUZZ_EXAMPLES=1000 searches deeper (the default suite runs 40 cases per test)."""

BYTE_DAMAGE = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1)),
    st.tuples(st.just("flip"), st.floats(0, 1), st.integers(1, 255)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.binary(min_size=1, max_size=32)),
    st.tuples(st.just("random"), st.binary(max_size=512)),
)


def damaged(data: bytes, damage) -> bytes:
    """`data` with one `BYTE_DAMAGE` applied."""
    kind, *how = damage
    at = min(int(how[0] * len(data)), max(len(data) - 1, 0)) if kind != "random" else 0
    if kind == "truncate":
        return data[:int(how[0] * len(data))]
    if kind == "flip":
        return data[:at] + bytes([data[at] ^ how[1]]) + data[at + 1:] if data else data
    if kind == "insert":
        return data[:at] + how[1] + data[at:]
    return how[0]


BAD_ARRAYS = st.one_of(
    st.just(np.array([[np.nan, 1.0]], np.float32)), st.just(np.array([np.inf], np.float32)),
    st.just(np.zeros((0,), np.float32)), st.just(np.zeros((2, 3, 4, 5), np.float32)),
    st.just(np.array(["x"])), st.just(np.array([1, 2], np.int8)), st.just(np.array(True)),
    st.just(np.array([1 + 2j])), st.just(np.float32(3.0)), st.just(np.full((3, 2), -1.0, np.float64)),
)
BAD_JSON = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                     st.text(max_size=8), st.lists(st.integers(), max_size=3), st.just({}), st.just({"a": [1]}))


def npz_bytes(arrays: dict) -> bytes:
    handle = io.BytesIO()
    np.savez(handle, **arrays)
    return handle.getvalue()


def npz_arrays(data: bytes) -> dict:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return {name: npz[name] for name in npz.files}


def huge_member(data: bytes, name: str) -> bytes:
    """The .npz `data` with member `name` replaced by a .npy header that declares 2**40 float32s and holds 8."""
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (1099511627776,), }"
    header += " " * (63 - len(header) % 64) + "\n"
    npy = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + b"\x00" * 32
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as source, zipfile.ZipFile(out, "w") as target:
        for item in source.namelist():
            target.writestr(item, npy if item == f"{name}.npy" else source.read(item))
    return out.getvalue()


NPZ_DAMAGE = st.one_of(
    st.tuples(st.just("array"), st.integers(0, 50), BAD_ARRAYS),
    st.tuples(st.just("drop"), st.integers(0, 50)),
    st.tuples(st.just("json"), st.integers(0, 50), BAD_JSON),
    st.tuples(st.just("huge"), st.integers(0, 50)),
)


def damaged_npz(data: bytes, damage, json_name: str) -> bytes:
    """The valid .npz `data` rebuilt with one `NPZ_DAMAGE`: an array replaced or dropped, a field of its
    metadata JSON (member `json_name`) given a wrong value, or a member declaring a huge shape."""
    arrays = npz_arrays(data)
    names = sorted(arrays)
    kind, index, *what = damage
    name = names[index % len(names)]
    if kind == "array":
        arrays[name] = what[0]
    elif kind == "drop":
        del arrays[name]
    elif kind == "json":
        meta = json.loads(str(arrays[json_name]))
        keys = sorted(meta)
        meta[keys[index % len(keys)]] = what[0]
        arrays[json_name] = np.array(json.dumps(meta), dtype=np.str_)
    else:
        return huge_member(data, name)
    return npz_bytes(arrays)


def refused_or_read(read, path: Path, error: type[Exception]) -> None:
    """`read(path)` returns, or raises `error` with a one-line message; any other exception fails."""
    try:
        read(path)
    except error as refusal:
        assert "\n" not in str(refusal), f"a refusal of more than one line: {refusal}"


# -- the readers, each with a valid file


@pytest.fixture(scope="module")
def tube_file(tmp_path_factory) -> bytes:
    from tubedagger.tube.io import save_tube
    from tubedagger.tube.tube import ball_tube

    path = tmp_path_factory.mktemp("tube") / "t.npz"
    t = np.arange(6, dtype=np.float32)
    save_tube(ball_tube(t, np.stack([t, 2 * t], 1), 0.5), path, {"env": "nav2d", "variant": "obs"},
              extras={"coverage": np.ones(6)})
    return path.read_bytes()


@pytest.fixture(scope="module")
def recordings_file(tmp_path_factory) -> bytes:
    from tubedagger.tube.recorded import make_recordings, save_recordings

    path = tmp_path_factory.mktemp("rec") / "r.npz"
    rng = np.random.default_rng(0)
    save_recordings(make_recordings(obs=rng.normal(size=(3, 5, 2)), actions=rng.uniform(-1, 1, (3, 5, 1)),
                                    action_low=-np.ones(1), action_high=np.ones(1), rewards=np.ones((3, 5)),
                                    metadata={"env": "toy"}), path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def progress_file(tmp_path_factory) -> bytes:
    from tubedagger.host.progress_file import save_progress

    path = tmp_path_factory.mktemp("progress") / "p.npz"
    save_progress(path, run_id="r", iteration=2, streak=1, carry={"w": np.zeros(3, np.float32)},
                  metrics=[{"eval/reward": np.float32(1.0)}, {"eval/reward": np.float32(2.0)}],
                  episodes={"obs": np.zeros((2, 3), np.float32)}, episodes_done=2)
    return path.read_bytes()


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory) -> bytes:
    from tubedagger.experiments.datasets import write_dataset

    run = tmp_path_factory.mktemp("dataset")
    record = {"obs": np.zeros((3, 2), np.float32), "action": np.zeros((3, 1), np.float32),
              "reward": np.zeros(3, np.float32), "holdout": np.zeros(3, bool), "expert_acted": np.ones(3, bool),
              **{name: np.arange(3, dtype=np.int32) for name in ("iteration", "episode", "step")},
              "dropped": 0, "action_low": [-1.0], "action_high": [1.0]}
    return write_dataset(run, "cell", record).read_bytes()


def read_dataset(path):
    from tubedagger.experiments.datasets import load_dataset_file

    load_dataset_file(path)


def read_tube(path):
    from tubedagger.tube.io import load_tube, load_tube_extras

    load_tube(path)
    load_tube_extras(path)


def read_recordings(path):
    from tubedagger.tube.recorded import load_recordings

    load_recordings(path)


def read_progress(path):
    from tubedagger.host.progress_file import load_progress

    load_progress(path, run_id="r")


def errors():
    from tubedagger.experiments.datasets import DatasetError
    from tubedagger.experiments.store import StoreError
    from tubedagger.experts.checkpoint import CheckpointError
    from tubedagger.host.progress_file import ProgressError
    from tubedagger.tube.io import TubeFileError
    from tubedagger.tube.recorded import RecordingsError

    return {"tube": TubeFileError, "recordings": RecordingsError, "progress": ProgressError,
            "expert": CheckpointError, "store": StoreError, "dataset": DatasetError}


NPZ_READERS = {"tube": (read_tube, "metadata_json"), "recordings": (read_recordings, "metadata_json"),
               "progress": (read_progress, "meta_json"), "dataset": (read_dataset, "meta_json")}


@pytest.mark.parametrize("kind", sorted(NPZ_READERS))
@CASES
@given(damage=BYTE_DAMAGE)
@example(damage=("truncate", 0.5)).via("a progress file cut short raised zipfile.BadZipFile")
def test_npz_readers_survive_damaged_bytes(kind, damage, request, tmp_path):
    valid = request.getfixturevalue(f"{kind}_file")
    path = tmp_path / "f.npz"
    path.write_bytes(damaged(valid, damage))
    refused_or_read(NPZ_READERS[kind][0], path, errors()[kind])


@pytest.mark.parametrize("kind", sorted(NPZ_READERS))
@CASES
@given(damage=NPZ_DAMAGE)
def test_npz_readers_survive_bad_arrays_and_metadata(kind, damage, request, tmp_path):
    read, json_name = NPZ_READERS[kind]
    path = tmp_path / "f.npz"
    path.write_bytes(damaged_npz(request.getfixturevalue(f"{kind}_file"), damage, json_name))
    refused_or_read(read, path, errors()[kind])


@pytest.fixture(scope="module")
def expert_folder(tmp_path_factory) -> dict[str, bytes]:
    from tests_failsafe_helpers import random_expert
    from tubedagger.experts import save_expert

    path = tmp_path_factory.mktemp("expert") / "e"
    save_expert(random_expert(), path)
    return {p.name: p.read_bytes() for p in path.iterdir()}


EXPERT_JSON_DAMAGE = st.tuples(st.sampled_from(["network", "metadata", "format_version", "format"]),
                               st.one_of(BAD_JSON, st.just({"obs_size": 2**40, "action_size": 2,
                                                            "policy_hidden_layer_sizes": [2**30, 2**30]})))


@CASES
@given(name=st.sampled_from(["expert.json", "params.msgpack"]), damage=BYTE_DAMAGE)
def test_the_expert_checkpoint_reader_survives_damaged_files(expert_folder, name, damage, tmp_path):
    from tubedagger.experts import load_expert

    folder = tmp_path / "e"
    folder.mkdir(exist_ok=True)
    for file, data in expert_folder.items():
        (folder / file).write_bytes(damaged(data, damage) if file == name else data)
    refused_or_read(load_expert, folder, errors()["expert"])


@CASES
@given(damage=EXPERT_JSON_DAMAGE, field=st.integers(0, 20), value=BAD_JSON)
def test_the_expert_checkpoint_reader_survives_bad_settings(expert_folder, damage, field, value, tmp_path):
    """Wrong types anywhere in expert.json, network sizes too large to build, NaN in the parameters."""
    from flax import serialization

    from tubedagger.experts import load_expert

    folder = tmp_path / "e"
    folder.mkdir(exist_ok=True)
    config = json.loads(expert_folder["expert.json"])
    key, replacement = damage
    config[key] = json.loads(json.dumps(replacement))  # a copy: `value` may be the same object
    if isinstance(config.get("network"), dict) and config["network"]:
        names = sorted(config["network"])
        config["network"][names[field % len(names)]] = value
    (folder / "expert.json").write_text(json.dumps(config))
    params = serialization.msgpack_restore(expert_folder["params.msgpack"])
    params["normalizer"]["mean"] = np.full_like(np.asarray(params["normalizer"]["mean"]), np.nan)
    (folder / "params.msgpack").write_bytes(serialization.msgpack_serialize(params))
    refused_or_read(load_expert, folder, errors()["expert"])


def test_an_expert_with_nan_parameters_is_refused(expert_folder, tmp_path):
    from flax import serialization

    from tubedagger.experts import load_expert
    from tubedagger.experts.checkpoint import CheckpointError

    folder = tmp_path / "e"
    folder.mkdir()
    (folder / "expert.json").write_bytes(expert_folder["expert.json"])
    params = serialization.msgpack_restore(expert_folder["params.msgpack"])
    params["normalizer"]["mean"] = np.full_like(np.asarray(params["normalizer"]["mean"]), np.nan)
    (folder / "params.msgpack").write_bytes(serialization.msgpack_serialize(params))
    with pytest.raises(CheckpointError, match="NaN or inf"):
        load_expert(folder)


@pytest.fixture(scope="module")
def store_cell(tmp_path_factory) -> bytes:
    import pandas as pd

    from tubedagger.experiments import ResultsStore

    root = tmp_path_factory.mktemp("store") / "run"
    ResultsStore(root, create=True).write("a", pd.DataFrame({"cell_id": "a", "iteration": [0, 1],
                                                             "eval/reward": [1.0, np.nan]}))
    return (root / "results" / "a.parquet").read_bytes()


@CASES
@given(damage=BYTE_DAMAGE)
def test_the_results_store_survives_damaged_cells(store_cell, damage, tmp_path):
    from tubedagger.experiments import ResultsStore

    root = tmp_path / "run"
    store = ResultsStore(root, create=True) if not root.exists() else ResultsStore(root)
    (root / "results" / "a.parquet").write_bytes(damaged(store_cell, damage))

    def read(_):
        ResultsStore(root).read()
        store.provenance("a")

    refused_or_read(read, root, errors()["store"])
    assert store.has("a") or store.quarantine("a") is not None  # a bad cell is moved aside, never lost


SWEEP = """name = "tiny"
env = "nav2d"
seeds = [0, 1]
algorithms = ["tube", "bc"]
[thresholds]
tube = [[0.5, 0.8]]
[tube]
batch_size = 64
gamma = 0.2
source = "gotube"
[loop]
iterations = 2
eval_episodes = 2
"""
TOML_VALUES = st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e308", "2e9", '"x"', '""', "[]", "[1, \"a\"]",
                               "true", "{}", "{ a = 1 }", "[[0.9, 0.1]]", "[[]]", "0.5", '"nav2d"'])


@CASES
@given(line=st.integers(0, 20), value=TOML_VALUES, damage=st.one_of(st.none(), BYTE_DAMAGE))
@example(line=5, value='"x"', damage=None).via("[tube] batch_size = \"x\" raised TypeError in max_samples' check")
def test_the_sweep_file_reader_survives_bad_values_and_bytes(line, value, damage, tmp_path):
    from tubedagger.experiments.config import load_sweep_config

    lines = SWEEP.splitlines()
    settable = [i for i, text in enumerate(lines) if " = " in text]
    at = settable[line % len(settable)]
    lines[at] = f"{lines[at].split(' = ')[0]} = {value}"
    text = ("\n".join(lines) + "\n").encode()
    path = tmp_path / "s.toml"
    path.write_bytes(damaged(text, damage) if damage is not None else text)
    refused_or_read(load_sweep_config, path, ValueError)


@CASES
@given(damage=BYTE_DAMAGE)
def test_a_damaged_kept_program_is_traced_again(damage, tmp_path):
    """A kept program (`programs.export`) that cannot be read back is not used: its reader says so (None)."""
    import jax
    import jax.numpy as jnp

    from tubedagger.programs.export import _read, exported_program

    folder = tmp_path / "programs"
    if not folder.is_dir():
        exported_program(lambda x: jnp.sin(x) * 2, (jax.ShapeDtypeStruct((3,), jnp.float32),), folder, "p")
    (path,) = folder.iterdir()
    original = path.read_bytes()
    try:
        path.write_bytes(damaged(original, damage))
        loaded = _read(path)
        assert loaded is None or len(loaded) == 2
    finally:
        path.write_bytes(original)
