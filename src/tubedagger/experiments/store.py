"""The results store of a run folder: Parquet, one row per run x iteration, resumable.

Layout of RUN_DIR:

    store.json              {"format": "tubedagger-results", "format_version": 1, ...}
    results/<cell>.parquet  the rows of one finished cell (all its iterations); its schema metadata holds
                            the cell's provenance (`tubedagger.provenance`: command, revision, machine, date)

A cell is one run: (algorithm, tube variant, thresholds, seed) under one
sweep config; its id is a hash of everything that determines it. Each cell
file is written to a temporary name, flushed to disk and renamed, so an
interrupted sweep leaves only whole cells behind and a rerun skips exactly
those. A cell file that is there but unreadable (a disk error, a copy cut
short) does not count as stored: `has` reads it back, `quarantine` moves it
aside to results/<cell>.parquet.corrupt (never deleted) so that the cell is
computed again, and `read` names it instead of failing inside pyarrow.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd

from tubedagger.io_utils import atomic_output, check_file_header, check_output, file_header, fsync_path, one_line

FORMAT = "tubedagger-results"
FORMAT_VERSION = 1
PROVENANCE_KEY = b"tubedagger.provenance"
"""The Parquet schema metadata key of a cell's provenance (JSON)."""
REQUIRED_COLUMNS = ("cell_id", "iteration")
"""Columns every cell file has (its rows name their cell)."""


class StoreError(ValueError):
    """A run folder that is missing, empty, or written by an incompatible version."""


class ResultsStore:
    """The Parquet results of one run folder (see the module docstring)."""

    def __init__(self, root: str | Path, *, create: bool = False, parents: bool = False):
        """Open the run folder at `root`; with `create`, make it (its parent must exist unless `parents`)."""
        self.root = Path(root)
        self.results = self.root / "results"
        header = self.root / "store.json"
        if header.is_file():
            self._check_header(header)
        elif create:
            self.check_new(self.root, parents=parents)
            self.root.mkdir(parents=parents, exist_ok=True)
            self.results.mkdir(exist_ok=True)
            with atomic_output(header) as tmp:
                Path(tmp).write_text(json.dumps(file_header(FORMAT, FORMAT_VERSION)))
        elif not self.root.is_dir():
            raise StoreError(f"no run folder at {self.root}")
        else:
            raise StoreError(f"{self.root} has no store.json; not a tubedagger run folder")

    @staticmethod
    def check_new(root: str | Path, *, parents: bool = False) -> None:
        """Raise unless `root` can become a run folder: it is one already, or it is missing (with its parent
        there, or `parents`) or an empty folder. Creates nothing: call it before any work."""
        root = Path(root)
        if (root / "store.json").is_file():
            return
        check_output(root, kind="folder", overwrite=True, parents=parents, what="run folder")
        if root.is_dir() and any(root.iterdir()):
            raise StoreError(f"{root} exists and is not a tubedagger run folder (no store.json); "
                             "choose a new folder")

    @staticmethod
    def _check_header(header: Path) -> None:
        try:
            meta = json.loads(header.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise StoreError(f"cannot read {header}: {error}") from error
        check_file_header(meta, where=header, format_name=FORMAT, versions=(FORMAT_VERSION,), error=StoreError)

    def _path(self, cell_id: str) -> Path:
        return self.results / f"{cell_id}.parquet"

    def problem(self, cell_id: str) -> str | None:
        """Why the cell's file does not hold its rows ('missing', or what is wrong with it); None when it does."""
        return self._load(cell_id)[1]

    def _load(self, cell_id: str) -> tuple[pd.DataFrame | None, str | None]:
        path = self._path(cell_id)
        if not path.is_file():
            return None, "missing"
        try:
            frame = pd.read_parquet(path, engine="pyarrow")
        except Exception as error:  # pyarrow raises ArrowInvalid, OSError, ... on bad bytes
            return None, f"is unreadable ({type(error).__name__}: {one_line(error)})"
        return frame, self._frame_problem(frame, cell_id)

    @staticmethod
    def _frame_problem(frame: pd.DataFrame, cell_id: str) -> str | None:
        absent = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
        if absent:
            return f"has no column {', '.join(absent)}"
        if frame.empty:
            return "has no rows"
        if set(frame["cell_id"].astype(str)) != {cell_id}:
            return f"holds rows of another cell ({', '.join(sorted(set(frame['cell_id'].astype(str))))})"
        return None

    def has(self, cell_id: str) -> bool:
        """Whether the cell's rows are in the store: its file is there, readable, with its own rows."""
        return self.problem(cell_id) is None

    def quarantine(self, cell_id: str) -> Path | None:
        """Move a cell file that `has` rejects aside (results/<cell>.parquet.corrupt[.N]); return where, or None."""
        path = self._path(cell_id)
        if not path.is_file() or self.has(cell_id):
            return None
        target, n = path.with_name(path.name + ".corrupt"), 1
        while target.exists():
            target, n = path.with_name(f"{path.name}.corrupt.{n}"), n + 1
        os.replace(path, target)
        fsync_path(self.results)
        return target

    def cells(self) -> list[str]:
        """Ids of the cells with a file in the store (see `has` for whether each is whole)."""
        return sorted(p.stem for p in self.results.glob("*.parquet"))

    def write(self, cell_id: str, rows: pd.DataFrame, *, provenance: dict | None = None) -> Path:
        """Store one finished cell's rows atomically, with where they came from; a cell is written once.

        `provenance` defaults to this process's (`tubedagger.provenance.provenance()`); a cell computed
        elsewhere (a Ray worker) passes the machine it ran on.
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        from tubedagger.provenance import provenance as current

        if rows.empty:
            raise ValueError(f"cell {cell_id} has no rows")
        path = self._path(cell_id)
        self.results.mkdir(exist_ok=True)
        table = pa.Table.from_pandas(rows, preserve_index=False)
        metadata = {**(table.schema.metadata or {}), PROVENANCE_KEY: json.dumps(provenance or current())}
        with atomic_output(path, overwrite=False) as tmp:
            pq.write_table(table.replace_schema_metadata(metadata), tmp)
        return path

    def provenance(self, cell_id: str) -> dict | None:
        """The provenance a cell file was written with; None for files written before it was recorded."""
        import pyarrow.parquet as pq

        try:
            raw = (pq.read_schema(self._path(cell_id)).metadata or {}).get(PROVENANCE_KEY)
            return json.loads(raw) if raw else None
        except (OSError, ValueError) as error:  # pyarrow's ArrowInvalid is a ValueError
            raise StoreError(f"{self._path(cell_id)} is unreadable ({type(error).__name__}: {one_line(error)})") \
                from error

    def cell_table(self) -> pd.DataFrame:
        """One row per stored cell: its first row's columns that name it (cell_id, label, seed, env, sweep,
        algorithm, variant, setting, beta_minus, beta_plus, config_json), sorted by cell id."""
        frame = self.read()
        names = [c for c in ("cell_id", "label", "seed", "env", "sweep", "algorithm", "variant", "setting",
                             "beta_minus", "beta_plus", "config_json") if c in frame.columns]
        return frame.drop_duplicates("cell_id")[names].reset_index(drop=True)

    def read_cell(self, cell_id: str) -> pd.DataFrame:
        """The rows of one stored cell (StoreError when it is missing or unreadable)."""
        frame, problem = self._load(cell_id)
        if problem is not None:
            raise StoreError(f"{self._path(cell_id)} {problem}")
        return frame

    def read(self) -> pd.DataFrame:
        """All rows, sorted by cell and iteration; StoreError when there are none."""
        parts = []
        for path in sorted(self.results.glob("*.parquet")):
            frame, problem = self._load(path.stem)
            if problem is not None:
                raise StoreError(f"{path} {problem}; rerun the sweep on {self.root} to compute that cell again")
            parts.append(frame)
        if not parts:
            raise StoreError(f"{self.root} holds no results yet")
        return pd.concat(parts, ignore_index=True).sort_values(["cell_id", "iteration"], ignore_index=True)
