"""What a sweep cell and a host run share: the cell, its id, the plan's loops, its rows, its log, its novice.

    cells = plan_cells(spec, shared_key=..., variants=...)       # algorithm, variant, setting, seed
    rows = cell_rows(cell, metrics, experiment=spec.name, env=..., seconds=..., record={...})
    store_cell(run_dir, store, cell, rows, novice=checkpoint, dataset=record)  # log, novice, dataset, store

Both experiment layers (`experiments.sweep`: compiled groups of cells;
`host.experiment`: one host-driven run per cell) plan their cells with
`plan_cells`, build their rows with `cell_rows` (one row per iteration, the
same columns: what `tubedagger report` reads), and store each finished cell
with `store_cell`, in the order that keeps a run folder whole: the
TensorBoard log first, the kept novice and the aggregated dataset
(`experiments.datasets`) next, the results store last (a stored cell always
has all three). What differs is only what determines a cell
(the key each layer hashes into its id) and how its metrics are computed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd


@dataclasses.dataclass(frozen=True, kw_only=True)
class Cell:
    """One run of a sweep."""

    algorithm: str
    variant: str | None
    """Tube variant for algorithms built from a tube, else None."""
    params: dict
    """The gate's traced parameters, every field resolved ({name: float})."""
    swept: bool
    """The (β−, β+) pair comes from the sweep's threshold grid."""
    seed: int
    cell_id: str
    run_params: object = dataclasses.field(default=None, compare=False, repr=False)
    """The `loop.RunParams` the cell runs with: the spec's object (`ExperimentSpec.run_params`), built once."""

    def to_dict(self) -> dict:
        """The cell as JSON-ready values (its `run_params` are `params` and the spec's loop parameters)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "run_params"}

    @property
    def group(self) -> tuple[str, str | None]:
        """Cells of one group share a compiled program."""
        return self.algorithm, self.variant

    @property
    def setting(self) -> str:
        """'(β−, β+)' of a swept cell, else '' (the algorithm's fixed parameters)."""
        return f"({self.params['beta_minus']:g}, {self.params['beta_plus']:g})" if self.swept else ""

    @property
    def label(self) -> str:
        parts = [self.algorithm + (f"-{self.variant}" if self.variant else "")]
        if self.swept:
            parts.append(f"b{self.params['beta_minus']:g}-{self.params['beta_plus']:g}")
        return "_".join(parts + [f"seed{self.seed}"])


def cell_id(key: dict) -> str:
    """16 hex digits of sha256 over the key's sorted JSON: what determines a cell, and nothing else."""
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def plan_cells(spec, *, shared_key: Callable[[str, Any, Any, str | None], dict],
               variants: Callable[[Any], tuple] = lambda entry: (None,),
               swept: Callable[[str], bool] = lambda algorithm: False) -> list[Cell]:
    """Every cell of `spec` (an `ExperimentSpec`): algorithm-major, then variant, setting, seed.

    `shared_key(algorithm, entry, run_params, variant)` is what determines the cells of that algorithm,
    variant and setting besides their resolved parameters and seed (which are added here);
    `variants(entry)` the tube variants of an algorithm (None for one without a tube); `swept(algorithm)`
    whether its (β−, β+) pairs come from a threshold grid.
    """
    from tubedagger.loop import get_algorithm

    cells = []
    for algorithm in spec.algorithms:
        entry = get_algorithm(algorithm)
        for variant in variants(entry):
            for run_params in spec.run_params(algorithm):
                params = run_params.gate.to_dict()
                shared = shared_key(algorithm, entry, run_params, variant)
                for seed in spec.seeds:
                    cells.append(Cell(algorithm=algorithm, variant=variant, params=params, swept=swept(algorithm),
                                      seed=seed, cell_id=cell_id({**shared, "params": params, "seed": seed}),
                                      run_params=run_params))
    return cells


def cell_rows(cell: Cell, metrics: dict, *, experiment: str, env: str, seconds: float, record: dict,
              constants: dict | None = None) -> pd.DataFrame:
    """The cell's rows: one per iteration, its per-iteration metrics, its run/* totals and `constants` (the
    tube's tube/* facts) in every row, led by what names the cell.

    `metrics`: one run's {name: (iterations,) array, "run/...": scalar}; `record`: the spec that planned the
    cell ({"sweep": ...} or {"host": ...}), stored with the cell as config_json.
    """
    from tubedagger import __version__

    per_iteration = {k: np.asarray(v) for k, v in metrics.items() if not k.startswith("run/")}
    frame = pd.DataFrame({k: v.astype(np.float64) for k, v in per_iteration.items()})
    frame.insert(0, "iteration", np.arange(len(frame)))
    for key, value in metrics.items():
        if key.startswith("run/"):
            frame[key] = float(np.asarray(value))
    for key, value in (constants or {}).items():
        frame[key] = value
    meta = {"sweep": experiment, "env": env, "algorithm": cell.algorithm, "variant": cell.variant or "",
            "beta_minus": cell.params.get("beta_minus", np.nan), "beta_plus": cell.params.get("beta_plus", np.nan),
            "thresholds_swept": cell.swept, "setting": cell.setting, "seed": cell.seed, "cell_id": cell.cell_id,
            "label": cell.label, "group_seconds": seconds, "package_version": __version__,
            "config_json": json.dumps({**record, "cell": cell.to_dict()}, sort_keys=True, default=str)}
    for i, (key, value) in enumerate(meta.items()):
        frame.insert(i, key, value)
    return frame


def write_tensorboard_log(run_dir: Path, rows: pd.DataFrame, label: str) -> Path:
    """Write the cell's TensorBoard log to RUN_DIR/tensorboard/<label>/, whole: built in a temporary folder and
    swapped in, so a killed sweep leaves either no log or a complete one, and a cell computed again replaces
    its log instead of appending a second copy of its events."""
    from tensorboardX import SummaryWriter

    from tubedagger.io_utils import atomic_directory

    # Per-iteration metrics only: run/* totals and the tube's tube/* facts are constant per cell.
    metric_columns = [c for c in rows.columns if "/" in c and not c.startswith(("run/", "tube/"))
                      and pd.api.types.is_numeric_dtype(rows[c])]
    target = run_dir / "tensorboard" / label
    with atomic_directory(target, overwrite=True, parents=True) as tmp:
        with SummaryWriter(str(tmp)) as writer:
            for _, row in rows.iterrows():
                for column in metric_columns:
                    if np.isfinite(row[column]):  # e.g. no gate scores for BC: NaN, which TensorBoard rejects
                        writer.add_scalar(column, float(row[column]), int(row["iteration"]))
    return target


def has_tensorboard_log(run_dir: Path, label: str) -> bool:
    folder = run_dir / "tensorboard" / label
    return folder.is_dir() and any(p.name.startswith("events.") for p in folder.iterdir())


NOVICES = "novices"
"""RUN_DIR/novices/<cell label>/: the kept novices, in the expert checkpoint format."""


def store_cell(run_dir: Path, store, cell: Cell, rows: pd.DataFrame, *, novice=None, dataset: dict | None = None,
               provenance: dict | None = None) -> None:
    """A finished cell into its run folder: its TensorBoard log, its kept novice (an `experts.Expert`, or
    None), its aggregated dataset (`experiments.datasets.dataset_record`, or None), then its rows into the
    results store, in that order, so that a stored cell always has them."""
    write_tensorboard_log(run_dir, rows, cell.label)
    if novice is not None:
        from tubedagger.experts import save_expert

        (run_dir / NOVICES).mkdir(exist_ok=True)
        save_expert(novice, run_dir / NOVICES / cell.label, overwrite=True)
    if dataset is not None:
        from tubedagger.experiments.datasets import write_dataset

        write_dataset(run_dir, cell.cell_id, dataset)
    store.write(cell.cell_id, rows, provenance=provenance)


def find_cells(table: pd.DataFrame, name: str) -> pd.DataFrame:
    """The stored cells that `name` names: a cell's label (one seed: 'tube-obs_b0.5-0.8_seed0', as
    `certify-run --cell` takes it), or that label without its '_seed<N>' (every seed of that setting).

    `table`: one row per stored cell with its "label" and "seed" (`ResultsStore.cell_table`). ValueError
    listing the known names when none matches.
    """
    labels = table["label"].astype(str)
    seeds = table["seed"] if "seed" in table else [None] * len(table)  # rows written by hand may lack it
    settings = pd.Series([label if seed is None else label.removesuffix(f"_seed{seed}")
                          for label, seed in zip(labels, seeds)], index=table.index)
    found = table[(labels == name) | (settings == name)]
    if found.empty:
        known = sorted(set(settings))
        raise ValueError(f"no cell {name!r} in the run folder; allowed: {', '.join(known) or 'none'} (all its "
                         "seeds), or one of them with _seed<N> (one seed)")
    return found.sort_values("seed", kind="stable") if "seed" in found else found
