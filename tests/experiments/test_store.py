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
