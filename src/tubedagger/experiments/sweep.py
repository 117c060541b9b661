"""Run a sweep into a run folder: tubes once, then every cell, resumable.

Cells that share a compiled program (same algorithm and tube variant) run
as one `jax.vmap` over their seeds and thresholds; each finished cell is
written to the results store at once (see `experiments.store`), so an
interrupted sweep resumes with the cells it lacks. TensorBoard logs go to
RUN_DIR/tensorboard/<cell label>/, each written whole (to a temporary folder,
renamed into place) before its cell is stored.

Resuming gives the uninterrupted run's results bit for bit: a group with any
cell missing is run again whole, with all its planned cells, and only the
missing cells are stored. (A vmapped program of another width is another XLA
program: a cell run in a group of 1 differs from the same cell in a group of
2 by ~1e-6, so running only the missing cells would not reproduce them.) The
price is recomputing a partly stored group's stored cells.

A new run folder is born under a hidden sibling name (.<name>.<pid>.<random>.new)
and renamed into place once everything before the cells (expert, plan,
tubes) has succeeded, so a failed start leaves no run folder behind.

Run folder:

    config.json         the sweep config (a rerun must use the same one)
    store.json, results/  the Parquet results store
    tubes/<variant>.npz the expert's tube per variant, with its figures
    tensorboard/        one event log per run
    datasets/<cell>.npz each run's aggregated dataset (`experiments.datasets`), written before its cell
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
import warnings
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pandas as pd

from tubedagger.experiments.cells import (Cell, cell_id, cell_rows, has_tensorboard_log, plan_cells, store_cell,
                                         write_tensorboard_log)
from tubedagger.experiments.config import AUTO, SweepConfig
from tubedagger.experiments.expert_tube import resolve_expert
from tubedagger.experiments.group_runner import GroupRunner
from tubedagger.experiments.store import ResultsStore, StoreError
from tubedagger.io_utils import atomic_output, staging_done

EXECUTORS = ("local", "ray")
"""Where a sweep's groups run: this process, or tasks on a Ray cluster."""

SweepProgress = Callable[[str, dict], None]
"""Called on the host with (event, info): "tube" (variant, samples, coverage), "tube done" (variant,
samples), "warning" (variant, message),
"group" (label, cells), "iteration" (label, done, total), "cell" (label)."""


def plan(config: SweepConfig, expert_hash: str) -> list[Cell]:
    """Every cell of the sweep, in a stable order.

    A cell id covers what determines the run: env, expert, the tube
    settings (for algorithms built from a tube), the algorithm's resolved
    LoopConfig, the loop parameters, the algorithm, its options, the tube
    variant, its resolved parameters and the seed. It does not cover the
    sweep's name nor its other cells, so cells shared by two configs have
    the same id.
    """
    def shared_key(algorithm, entry, run_params, variant) -> dict:
        shared = {"env": config.env, "expert": expert_hash, "loop": dataclasses.asdict(config.loop_config(algorithm)),
                  "loop_params": run_params.loop.to_dict(), "algorithm": algorithm,
                  "options": config.options.get(algorithm, {}), "variant": variant}
        if entry.needs_tube:
            shared["tube"] = config.tube.to_dict()
            if config.tube.source is not None:  # what the source adds: e.g. the recordings' sha256
                shared["tube"]["source"] = config.tube.tube_source(run_params.loop.to_dict()["sigma"]).identity()
        if config.novice is not None:  # keeping the novice changes the compiled program; absent, ids stay as they were
            shared["novice"] = config.novice
        if config.unsafe is not None:  # so do unsafe boxes
            shared["unsafe"] = config.unsafe
        return shared

    return plan_cells(config, shared_key=shared_key,
                      variants=lambda entry: config.tube_variants if entry.needs_tube else (None,),
                      swept=lambda algorithm: algorithm in config.thresholds)


def _tube_for(config: SweepConfig, resolved, variant: str, run_dir: Path, horizon: int,
              progress: SweepProgress | None):
    """(tube, TubeInfo) of RUN_DIR/tubes/<variant>.npz: verified if stored, else built and saved with figures.

    The config's tube source (`experiments.tube_sources`; GoTube by default) builds it, and
    `experiments.tube_store.ensure_tube` keeps it: a stored tube must match the env, dimension, variant and
    the source's record; an unconverged tube is refused; slice 0 is checked against the env's resets.
    """
    from tubedagger.experiments.tube_sources import TubeRequest
    from tubedagger.experiments.tube_store import ensure_tube
    from tubedagger.loop import LoopParams

    def report(samples, info):
        if progress is not None:
            progress("tube", {"variant": variant, "samples": samples, **info})

    sigma = LoopParams(**config.loop_params).sigma
    request = TubeRequest(resolved=resolved, space=variant, horizon=config.tube.horizon or horizon, sigma=sigma,
                          progress_fn=report)
    path = run_dir / "tubes" / f"{variant.replace('+', '-')}.npz"
    if variant == AUTO:  # one rule picks the tube and the gate's thresholds (`experiments.auto_tube`)
        from tubedagger.experiments.auto_tube import auto_source

        source = auto_source(config.tube, sigma, config.loop)
    else:
        source = config.tube.tube_source(sigma)
    tube, info = ensure_tube(path, source, request)
    if progress is not None:
        progress("tube done", {"variant": variant, "samples": int(info.scalars.get("tube/samples", 0))})
    for warning in info.warnings:
        warnings.warn(f"tube {variant}: {warning}", TubeWarning, stacklevel=2)
        if progress is not None:
            progress("warning", {"variant": variant, "message": warning})
    return tube, info


class TubeWarning(UserWarning):
    """A sweep's tube has a caveat (unconverged, slice 0 misses resets): also recorded in its results."""


@dataclasses.dataclass(frozen=True)
class GroupProgram:
    """One group's compiled programs (`loop.drive.compile_batch`) with the inputs they were compiled for."""

    cells: list
    batch: object
    """the `loop.drive.CompiledBatch`."""
    keys: object
    """(C, 2) the cells' seeds' keys."""
    params: object
    """RunParams with (C,) leaves."""
    keep: str | None
    """The kept novice ("final", "best") or None."""


def compile_group(config: SweepConfig, cells: list[Cell], tube, *, expert=None,
                  on_compile: Callable[[str, float], None] | None = None, keep_novices: bool = False,
                  demonstrations: Callable | None = None) -> GroupProgram:
    """Build and compile one group's vmapped programs (demonstrate unless given, start, iteration, finish)
    without running them.

    `expert` is the sweep's loaded expert; None loads it (a Ray worker).
    With `keep_novices` and `config.novice`, the programs keep each cell's
    novice (gates of one member that learn interactively).
    `demonstrations(program, cells)` gives the cells' demonstrations when
    several groups share them (`GroupRunner`); None: the group's own.
    """
    import jax

    from tubedagger.experts.train import expert_env
    from tubedagger.loop import compile_batch, make_program, stack
    from tubedagger.loop.drive import OWN

    expert = expert if expert is not None else resolve_expert(config.env, config.expert).expert
    algorithm = cells[0].algorithm
    gate = config.gate(algorithm, tube)
    keep = config.novice if keep_novices and gate.members == 1 and gate.interactive else None
    program = make_program(expert_env(expert), expert, gate=gate, config=config.loop_config(algorithm),
                           keep_novice=keep, unsafe=config.unsafe)
    params = stack([cell.run_params for cell in cells])
    keys = jax.numpy.stack([jax.random.PRNGKey(cell.seed) for cell in cells])
    from tubedagger.programs.cache import program_store
    from tubedagger.programs.export import program_key

    # What the programs close over: the cells' ids (env, expert hash, loop, gate, options, tube settings,
    # variant, seeds), the kept novice, the unsafe boxes and the tube's own numbers.
    tube_digest = None if tube is None else hashlib.sha256(b"".join(
        np.ascontiguousarray(np.asarray(leaf)).tobytes() for leaf in jax.tree_util.tree_leaves(tube))).hexdigest()
    key = program_key(f"group-{algorithm}", {"cells": [c.cell_id for c in cells], "keep": keep,
                                             "unsafe": config.unsafe, "tube": tube_digest})
    shared = OWN if demonstrations is None else demonstrations(program, cells)
    batch = compile_batch(program, keys, params, on_compile=on_compile, store=program_store(), key=key,
                          demonstrations=shared)
    return GroupProgram(cells=cells, batch=batch, keys=keys, params=params, keep=keep)


def run_group(config: SweepConfig, cells: list[Cell], tube, *, expert=None, tube_scalars: dict | None = None,
              iteration_fn: Callable[[], None] | None = None, novices: dict | None = None,
              datasets: dict | None = None, compiled: GroupProgram | None = None):
    """Run one group's cells as one vmapped batch; return {cell_id: rows}.

    Pure of the run folder (the Ray executor runs this in workers). `expert`
    is the sweep's loaded expert; None loads it (a Ray worker).
    `tube_scalars` (the tube's tube/* facts) go into every row. With
    `config.novice` and a dict `novices`, each cell's novice goes into it as
    {cell_id: Expert} (`loop.novice.novice_expert`), for gates of one member.
    With a dict `datasets`, each cell's final aggregated dataset goes into it
    as {cell_id: `experiments.datasets.dataset_record`}.
    `iteration_fn` is called on the host once per cell and iteration.
    `compiled` is the group's `compile_group`, when compiled ahead.
    """
    import jax

    expert = expert if expert is not None else resolve_expert(config.env, config.expert).expert
    if compiled is None:
        compiled = compile_group(config, cells, tube, expert=expert, keep_novices=novices is not None)
    def progress(iteration, out):  # one tick per cell: the bar counts cell-iterations
        for _ in cells:
            iteration_fn()

    start = time.perf_counter()
    metrics = compiled.batch.run(compiled.keys, compiled.params, progress if iteration_fn is not None else None)
    seconds = time.perf_counter() - start
    kept = metrics.pop("novice", None)
    batched = metrics.pop("dataset")  # the group's buffers, a leading (C,) axis: each cell's is sliced out
    if datasets is not None:
        from tubedagger.experiments.datasets import dataset_record

        loop = config.loop_config(cells[0].algorithm)
        for index, cell in enumerate(cells):
            datasets[cell.cell_id] = dataset_record(jax.tree_util.tree_map(lambda x: x[index], batched),
                                                    action_low=loop.action_low, action_high=loop.action_high)
    if kept is not None and novices is not None:
        from tubedagger.loop.novice import novice_expert

        meta = {k: expert.metadata.get(k) for k in ("env", "backend", "obs_mask")}
        for index, cell in enumerate(cells):
            one = jax.tree_util.tree_map(lambda x: x[index], kept)
            novices[cell.cell_id] = novice_expert(one["params"], one["obs_mean"], one["obs_std"], metadata={
                **meta, "source": f"sweep {config.name}, cell {cell.label} ({config.novice} novice)",
                "cell_id": cell.cell_id})
    record = {"sweep": config.to_dict()}
    return {cell.cell_id: cell_rows(cell, {k: v[index] for k, v in metrics.items()}, experiment=config.name,
                                    env=config.env, seconds=seconds, record=record, constants=tube_scalars)
            for index, cell in enumerate(cells)}


def _check_config_file(run_dir: Path, config: SweepConfig, *, write: bool = True) -> None:
    """Refuse a run folder that holds another sweep's config.json; write it when missing (and `write`)."""
    path = run_dir / "config.json"
    saved = config.to_dict()
    if path.is_file():
        try:
            previous = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise StoreError(f"cannot read {path}: {error}; restore it, or use a new folder") from None
        if previous != saved:
            previous = _normalized(previous)
        if previous != saved:
            changed = sorted(k for k in set(previous) | set(saved)
                             if not isinstance(previous, dict) or previous.get(k) != saved.get(k))
            raise ValueError(f"{run_dir} holds a sweep with another config (differs in {', '.join(changed)}); "
                             "use a new folder, or the same config to resume")
        return
    if write:
        with atomic_output(path) as tmp:
            Path(tmp).write_text(json.dumps(saved, indent=2, sort_keys=True))


def _normalized(recorded):
    """A config.json as this version writes it (a file that named a default, e.g. `[loop] iterations = 10`,
    and one that left it out are one sweep); the file as it is where it is no sweep config of this version."""
    from tubedagger.experiments.config import sweep_from_dict

    try:
        return sweep_from_dict(recorded).to_dict()
    except (TypeError, ValueError):
        return recorded


def run_sweep(config: SweepConfig, run_dir: str | Path, *, executor: str = "local", address: str | None = None,
              progress: SweepProgress | None = None, after_cell: Callable[[Cell], None] | None = None,
              parents: bool = False, beside: Callable[[Path], object] | None = None) -> ResultsStore:
    """Run every unfinished cell of `config` into `run_dir`; return its store.

    executor "local" runs the groups one after another in this process;
    "ray" sends each group to a Ray cluster at `address` (see
    `experiments.ray_executor`). `after_cell` is called after each cell is
    stored (tests use it to simulate an interruption). The parent folder of
    a new `run_dir` must exist unless `parents`.

    Everything is checked before the run folder is made (executor, expert,
    every cell's parameters, the folder itself and its config.json); a new
    folder appears only once its tubes are built, so a failure before that
    (a tube that does not converge, Ctrl-C) leaves no folder behind.
    A cell file that is there but unreadable is moved aside
    (`ResultsStore.quarantine`) and computed again; a stored cell without
    its TensorBoard log gets it written from its rows.

    `beside(run_dir)` is the caller's work that needs the run folder's tubes
    (the demo's tube diagnosis): called once they are in place, on a core of
    its own beside the groups (the local executor) or after them (Ray); the
    sweep returns once it has returned and raises what it raised.
    """
    from tubedagger.envs.registry import env_spec
    from tubedagger.io_utils import fsync_tree

    if executor not in EXECUTORS:
        raise ValueError(f"executor {executor!r}; allowed: {', '.join(EXECUTORS)}")
    if executor == "ray" and not address:
        raise ValueError("--executor ray needs --address (e.g. 'auto' or 'ray://host:10001' of a running cluster)")
    if executor == "ray" and config.novice is not None:
        raise ValueError(f"novice = {config.novice!r} keeps novices in this process only; allowed with executor 'local'")
    run_dir = Path(run_dir)
    ResultsStore.check_new(run_dir, parents=parents)  # a file, a foreign folder, a missing parent: before any work
    existing = (run_dir / "store.json").is_file()
    if existing:
        ResultsStore(run_dir)  # its header: format and version
        _check_config_file(run_dir, config, write=False)
    resolved = resolve_expert(config.env, config.expert)  # loaded and hashed once for the whole sweep
    expert = resolved.expert
    cells = plan(config, resolved.sha256)  # every cell's parameters validated
    horizon = config.loop.episode_length or env_spec(config.env).episode_length

    if existing:
        store = ResultsStore(run_dir)
        _check_config_file(run_dir, config)
        _remove_partial_writes(run_dir)
        for cell in cells:
            moved = store.quarantine(cell.cell_id)
            if moved is not None:
                message = f"cell {cell.label}: {store._path(cell.cell_id).name} was unreadable; moved to " \
                          f"{moved.name}, computing it again"
                warnings.warn(message, StoreWarning, stacklevel=2)
                if progress is not None:
                    progress("warning", {"variant": cell.variant or "", "message": message})
        folder = run_dir
    else:
        if parents:
            run_dir.parent.mkdir(parents=True, exist_ok=True)  # asked for
        folder = _new_folder(run_dir)
    pending = [c for c in cells if not store.has(c.cell_id)] if existing else list(cells)
    # A group with any cell missing runs whole (see the module docstring: bit-identical resumes).
    missing_groups = {c.group for c in pending}
    groups: dict[tuple, list[Cell]] = {}
    for cell in cells:
        if cell.group in missing_groups:
            groups.setdefault(cell.group, []).append(cell)
    runner = None
    try:
        if not existing:  # the new folder's store and config first, while it is empty; its tubes next
            ResultsStore(folder, create=True)
            _check_config_file(folder, config)
        if executor == "local":  # groups that need no tube compile and run while the tubes are built
            runner = GroupRunner(config, groups, compile_group=compile_group, run_group=run_group, report=progress,
                                 expert=expert, key_of=group_key, keep_novices=config.novice is not None,
                                 building_tubes=True)
            progress = runner.report  # one lock for the events of every thread
        built = {v: _tube_for(config, resolved, v, folder, horizon, progress)
                 for v in sorted({c.variant for c in pending if c.variant})}
        if runner is not None:
            runner.tubes_built()
        if not existing:
            fsync_tree(folder)
            _place(folder, run_dir)
    except BaseException:
        if runner is not None:
            runner.close()
        if not existing:
            shutil.rmtree(folder, ignore_errors=True)
            staging_done(folder)
        raise
    store = ResultsStore(run_dir)
    for cell in cells:  # a kill between a cell's store write and its log write left the cell without its log
        if store.has(cell.cell_id) and not has_tensorboard_log(run_dir, cell.label):
            write_tensorboard_log(run_dir, store.read_cell(cell.cell_id), cell.label)
    try:
        if runner is None:
            from tubedagger.experiments.ray_executor import run_groups_on_ray

            finished = run_groups_on_ray(config, groups, {v: tube for v, (tube, _) in built.items()},
                                         {v: info.scalars for v, (_, info) in built.items()}, run_group=run_group,
                                         address=address)
            results = ((rows, group_cells, {}, datasets, worker) for rows, group_cells, datasets, worker in finished)
        else:
            for variant, (tube, info) in built.items():
                runner.give_tube(variant, tube, info.scalars)
            if beside is not None:
                runner.beside("tube diagnosis", lambda: beside(run_dir))
            results = ((rows, group_cells, novices, datasets, None)
                       for rows, group_cells, novices, datasets in runner.results())
        _store_results(run_dir, store, results, {c.cell_id for c in pending}, progress, after_cell)
    finally:
        if runner is not None:
            runner.close()
    if runner is None and beside is not None:
        beside(run_dir)
    if config.certify:
        certify_best(run_dir)
    return store


def _store_results(run_dir: Path, store: ResultsStore, results: Iterable, pending_ids: set,
                   progress: SweepProgress | None, after_cell: Callable[[Cell], None] | None) -> None:
    """Write each finished group's pending cells: TensorBoard log, kept novice, dataset, then the store (in that
    order, so that a stored cell always has them). `results` yields (rows by cell id, cells, kept novices,
    datasets by cell id, the machine that computed them or None for this one)."""
    from tubedagger.provenance import provenance

    for rows_by_cell, group_cells, novices, datasets, worker in results:
        origin = None if worker is None else {**provenance(), "machine": worker}
        for cell in group_cells:
            if cell.cell_id not in pending_ids:
                continue  # stored before; recomputed only so that the group keeps its width
            store_cell(run_dir, store, cell, rows_by_cell[cell.cell_id], novice=novices.pop(cell.cell_id, None),
                       dataset=datasets.pop(cell.cell_id, None), provenance=origin)
            if progress is not None:
                progress("cell", {"label": cell.label})
            if after_cell is not None:
                after_cell(cell)


def certify_best(run_dir: Path):
    """The certificate of the best cell with a kept novice (RUN_DIR/certificate/<label>/certificate.json), made
    once per run folder: a resumed sweep whose best cell is certified reads it back. Returns (label, its JSON)."""
    from tubedagger.experiments.certify_run import CERTIFICATES, best_cell, certify_run

    label, _ = best_cell(run_dir)
    path = run_dir / CERTIFICATES / label / "certificate.json"
    if not path.is_file():
        certify_run(run_dir, cell=label, allow_unconverged=True)
    return label, json.loads(path.read_text())


def _remove_partial_writes(run_dir: Path) -> None:
    """Delete what a killed sweep left half-written: hidden temporary files and folders of its own atomic writes
    (results/.<cell>.parquet.*.tmp, datasets/.<cell>.npz.*.tmp, tensorboard/.<label>.*.tmp/; TensorBoard would
    show the latter as runs)."""
    from tubedagger.experiments.datasets import DATASETS

    for folder in (run_dir / "results", run_dir / DATASETS, run_dir / "tensorboard"):
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            if path.name.startswith(".") and path.name.endswith((".tmp", ".old")):
                shutil.rmtree(path) if path.is_dir() else path.unlink()


class StoreWarning(UserWarning):
    """A run folder held an unreadable cell file: it was moved aside and the cell computed again."""


def _new_folder(run_dir: Path) -> Path:
    """A hidden sibling of `run_dir` in which a new run folder is born (see `_place`)."""
    from tubedagger.io_utils import clear_debris, new_staging

    clear_debris(run_dir)  # the new folders of killed starts of this run folder
    return new_staging(run_dir, ".new", folder=True)


def _place(folder: Path, run_dir: Path) -> None:
    """Rename the finished new `folder` to `run_dir` (missing, or an empty folder: rename replaces it)."""
    import os

    from tubedagger.io_utils import fsync_path

    try:
        os.replace(folder, run_dir)
    except OSError as error:  # run_dir appeared meanwhile and is not empty
        raise StoreError(f"{run_dir} appeared while the sweep was starting ({error.strerror}); "
                         "choose a new folder") from None
    staging_done(folder)
    fsync_path(run_dir.parent)


def group_key(cells: list[Cell]) -> str:
    """The key of a group's program in `programs.cache.program_seconds`: what makes the program is the cells'
    plan (their ids cover env, expert, loop, gate) and this code (`programs.export.code_digest`: another version
    compiles its programs afresh, so its readings start again)."""
    from tubedagger.programs.export import code_digest

    return cell_id({"cells": [c.cell_id for c in cells], "code": code_digest()})


def load_results(run_dir: str | Path) -> pd.DataFrame:
    """All rows of a run folder's store (StoreError when missing or empty)."""
    return ResultsStore(run_dir).read()


__all__ = ["Cell", "StoreError", "load_results", "plan", "run_group", "run_sweep"]
