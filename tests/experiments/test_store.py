"""The results store: atomic cells, resumable reads, version and folder checks."""

import json

import pandas as pd
import pytest

from tubedagger.experiments import ResultsStore, StoreError


def rows(cell="a", iterations=3):
    return pd.DataFrame({"cell_id": cell, "iteration": range(iterations), "eval/reward": [1.0, 2.0, 3.0][:iterations]})


def test_write_read_and_has(tmp_path):
    store = ResultsStore(tmp_path / "run", create=True)
    store.write("b", rows("b"))
    store.write("a", rows("a"))
    assert store.has("a") and not store.has("c") and store.cells() == ["a", "b"]
    frame = ResultsStore(tmp_path / "run").read()
    assert list(frame["cell_id"]) == ["a"] * 3 + ["b"] * 3 and list(frame.columns) == ["cell_id", "iteration", "eval/reward"]
    assert not [p for p in (tmp_path / "run" / "results").iterdir() if p.suffix != ".parquet"]


def test_a_cell_is_written_once(tmp_path):
    store = ResultsStore(tmp_path / "run", create=True)
    store.write("a", rows())
    with pytest.raises(FileExistsError):
        store.write("a", rows())


def test_errors_for_missing_empty_foreign_and_incompatible_folders(tmp_path):
    with pytest.raises(StoreError, match="no run folder"):
        ResultsStore(tmp_path / "nothing")
    with pytest.raises(StoreError, match="no results yet"):
        ResultsStore(tmp_path / "run", create=True).read()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(StoreError, match="not a tubedagger run folder"):
        ResultsStore(tmp_path / "mine", create=True)
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["thesis.tex"]
    (tmp_path / "run" / "store.json").write_text(json.dumps({"format": "tubedagger-results", "format_version": 99,
                                                            "package_version": "9.9"}))
    with pytest.raises(StoreError, match="format_version 99"):
        ResultsStore(tmp_path / "run")


def test_a_corrupt_cell_is_not_stored_and_is_moved_aside_never_deleted(tmp_path):
    store = ResultsStore(tmp_path / "run", create=True)
    path = store.write("a", rows("a"))
    store.write("b", rows("b"))
    good = path.read_bytes()
    cases = {"cut short": good[: len(good) // 2], "empty": b"", "not parquet": b"PAR1 nonsense"}
    for name, data in cases.items():
        path.write_bytes(data)
        assert not store.has("a") and "unreadable" in store.problem("a"), name
        with pytest.raises(StoreError, match="a.parquet is unreadable"):
            store.read()
    rows("other").to_parquet(path, index=False)  # whole, but another cell's rows
    assert store.problem("a").startswith("holds rows of another cell")
    pd.DataFrame({"x": [1.0]}).to_parquet(path, index=False)
    assert store.problem("a") == "has no column cell_id, iteration"
    assert store.quarantine("b") is None  # whole: stays
    moved = store.quarantine("a")
    assert moved.name == "a.parquet.corrupt" and not path.exists() and store.problem("a") == "missing"
    path.write_bytes(b"again")
    assert store.quarantine("a").name == "a.parquet.corrupt.1"
    store.write("a", rows("a"))
    assert store.has("a") and list(store.read()["cell_id"].unique()) == ["a", "b"]


def test_a_new_store_needs_its_parent_unless_asked(tmp_path):
    from tubedagger.io_utils import MissingParentError

    with pytest.raises(MissingParentError, match=f"folder {tmp_path / 'typo'} does not exist"):
        ResultsStore(tmp_path / "typo" / "run", create=True)
    assert list(tmp_path.iterdir()) == []
    ResultsStore(tmp_path / "made" / "run", create=True, parents=True)
    assert (tmp_path / "made" / "run" / "store.json").is_file()
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        ResultsStore(tmp_path / "file", create=True)
