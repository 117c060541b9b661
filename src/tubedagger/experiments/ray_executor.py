"""Run sweep groups as Ray tasks on an existing cluster (`pip install -e ".[ray]"`).

Each group (cells sharing a compiled program) becomes one task that runs
`sweep.run_group` in a worker and returns the rows; the driver writes them
to the run folder's store, exactly as the local executor does, so a sweep
can move between executors and still resume.
"""

from __future__ import annotations

from typing import Iterable


def _group_task(config, cells, tube_leaves, tube_scalars):
    from tubedagger.experiments.sweep import run_group
    from tubedagger.tube import Tube

    tube = None if tube_leaves is None else Tube(**tube_leaves[0], horizon_rule=tube_leaves[1],
                                                 coordinates=tube_leaves[2])
    return run_group(config, cells, tube, tube_scalars=tube_scalars)


def _leaves(tube):
    import numpy as np

    if tube is None:
        return None
    arrays = {name: np.asarray(getattr(tube, name)) for name in ("t", "center", "metric", "radius")}
    return arrays, tube.horizon_rule, tube.coordinates


def run_groups_on_ray(config, groups: dict, tubes: dict, tube_scalars: dict, *, address: str | None) -> Iterable:
    """Submit every group at once; yield (rows by cell id, cells) as they finish, in submission order."""
    try:
        import ray
    except ImportError as error:
        raise ValueError("--executor ray needs Ray: pip install -e '.[ray]'") from error
    if not address:
        raise ValueError("--executor ray needs --address (e.g. 'auto' or 'ray://host:10001' of a running cluster)")
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    task = ray.remote(_group_task)
    futures = [(task.remote(config, cells, _leaves(tubes.get(variant)), tube_scalars.get(variant)), cells)
               for (algorithm, variant), cells in groups.items()]
    for future, cells in futures:
        yield ray.get(future), cells
