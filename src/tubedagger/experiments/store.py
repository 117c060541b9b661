"""The results store of a run folder: Parquet, one row per run x iteration, resumable.

Layout of RUN_DIR:

    store.json              {"format": "tubedagger-results", "format_version": 1, ...}
    results/<cell>.parquet  the rows of one finished cell (all its iterations)

A cell is one run: (algorithm, tube variant, thresholds, seed) under one
sweep config; its id is a hash of everything that determines it. Each cell
file is written to a temporary name and renamed, so an interrupted sweep
leaves only whole cells behind and a rerun skips exactly those.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from tubedagger.io_utils import atomic_output, check_file_header, file_header

FORMAT = "tubedagger-results"
FORMAT_VERSION = 1


class StoreError(ValueError):
    """A run folder that is missing, empty, or written by an incompatible version."""


class ResultsStore:
    """The Parquet results of one run folder (see the module docstring)."""

    def __init__(self, root: str | Path, *, create: bool = False):
        self.root = Path(root)
        self.results = self.root / "results"
        header = self.root / "store.json"
        if header.is_file():
            self._check_header(header)
        elif create:
            if self.root.is_dir() and any(self.root.iterdir()):
                raise StoreError(f"{self.root} exists and is not a tubedagger run folder (no store.json); "
                                 "choose a new folder")
            self.results.mkdir(parents=True, exist_ok=True)
            with atomic_output(header) as tmp:
                Path(tmp).write_text(json.dumps(file_header(FORMAT, FORMAT_VERSION)))
        elif not self.root.is_dir():
            raise StoreError(f"no run folder at {self.root}")
        else:
            raise StoreError(f"{self.root} has no store.json; not a tubedagger run folder")

    @staticmethod
    def _check_header(header: Path) -> None:
        try:
            meta = json.loads(header.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise StoreError(f"cannot read {header}: {error}") from error
        check_file_header(meta, where=header, format_name=FORMAT, versions=(FORMAT_VERSION,), error=StoreError)

    def _path(self, cell_id: str) -> Path:
        return self.results / f"{cell_id}.parquet"

    def has(self, cell_id: str) -> bool:
        """Whether the cell's rows are in the store."""
        return self._path(cell_id).is_file()

    def cells(self) -> list[str]:
        """Ids of the finished cells."""
        return sorted(p.stem for p in self.results.glob("*.parquet"))

    def write(self, cell_id: str, rows: pd.DataFrame) -> Path:
        """Store one finished cell's rows atomically; a cell is written once."""
        if rows.empty:
            raise ValueError(f"cell {cell_id} has no rows")
        path = self._path(cell_id)
        self.results.mkdir(parents=True, exist_ok=True)
        with atomic_output(path, overwrite=False) as tmp:
            rows.to_parquet(tmp, index=False, engine="pyarrow")
        return path

    def read(self) -> pd.DataFrame:
        """All rows, sorted by cell and iteration; StoreError when there are none."""
        parts = [pd.read_parquet(p, engine="pyarrow") for p in sorted(self.results.glob("*.parquet"))]
        if not parts:
            raise StoreError(f"{self.root} holds no results yet")
        return pd.concat(parts, ignore_index=True).sort_values(["cell_id", "iteration"], ignore_index=True)
