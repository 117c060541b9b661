"""Run sweep groups as Ray tasks on an existing cluster (`pip install -e ".[ray]"`).

Each group (cells sharing a compiled program) becomes one task that runs
the caller's `run_group` (`sweep.run_group`) in a worker and returns the rows; the driver writes them
to the run folder's store, exactly as the local executor does, so a sweep
can move between executors and still resume.
"""

from __future__ import annotations

from typing import Callable, Iterable

from tubedagger.io_utils import OperationFailed

RETRIES = 2
"""How often Ray runs a group's task again when its worker dies (a group is deterministic: the same rows)."""


def _group_task(run_group, config, cells, tube_leaves, tube_scalars):
    from tubedagger.provenance import machine
    from tubedagger.tube import Tube

    tube = None if tube_leaves is None else Tube(**tube_leaves[0], horizon_rule=tube_leaves[1],
                                                 coordinates=tube_leaves[2])
    datasets: dict = {}
    rows = run_group(config, cells, tube, tube_scalars=tube_scalars, datasets=datasets)
    return rows, datasets, machine()  # the worker's machine


def _leaves(tube):
    import numpy as np

    if tube is None:
        return None
    arrays = {name: np.asarray(getattr(tube, name)) for name in ("t", "center", "metric", "radius")}
    return arrays, tube.horizon_rule, tube.coordinates


class GroupsFailed(OperationFailed):
    """Groups whose Ray task failed (its worker died more often than Ray retries, or it raised): named, with
    every other group's cells stored; a rerun of the sweep computes the failed ones."""


def run_groups_on_ray(config, groups: dict, tubes: dict, tube_scalars: dict, *, run_group: Callable,
                      address: str | None) -> Iterable:
    """Submit every group at once, each a task of `run_group(config, cells, tube, tube_scalars=...)` (sent by
    reference: the workers import its module); yield (rows by cell id, cells, the worker's `provenance.machine()`)
    as each finishes. A task whose worker dies is run again by Ray (its `max_retries`); a group that still fails
    does not stop the others: once they are done, GroupsFailed names it. Each also yields the cells' datasets
    (by cell id) before the machine."""
    try:
        import ray
    except ImportError as error:
        raise ValueError("--executor ray needs Ray: pip install -e '.[ray]'") from error
    if not address:
        raise ValueError("--executor ray needs --address (e.g. 'auto' or 'ray://host:10001' of a running cluster)")
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    task = ray.remote(max_retries=RETRIES)(_group_task)
    pending = {task.remote(run_group, config, cells, _leaves(tubes.get(variant)), tube_scalars.get(variant)):
               (f"{algorithm}{'-' + variant if variant else ''}", cells)
               for (algorithm, variant), cells in groups.items()}
    failed = []
    while pending:
        (future,), _ = ray.wait(list(pending), num_returns=1)
        label, cells = pending.pop(future)
        try:
            rows, datasets, worker = ray.get(future)
        except ray.exceptions.RayError as error:
            first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            failed.append(f"{label} ({len(cells)} cells: {type(error).__name__}: {first})")
            continue
        yield rows, cells, datasets, worker
    if failed:
        raise GroupsFailed(f"{len(failed)} group(s) failed on Ray, the other cells are stored: {'; '.join(failed)}; "
                           "rerun the same sweep to compute them")
