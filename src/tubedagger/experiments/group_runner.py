"""A sweep's groups compiled and run on threads, one core each, beside the tube builds they do not need.

    runner = GroupRunner(config, groups, compile_group=compile_group, run_group=run_group, report=progress,
                         expert=expert, keep_novices=True, key_of=group_key, building_tubes=True)
    tubes = build the tubes ...                    # on this thread, holding one core; groups that need no
    runner.tubes_built()                           # tube compile and run meanwhile on the others
    runner.give_tube(variant, tube, scalars)       # the groups of that variant may start
    for rows, cells, novices, datasets in runner.results():   # each group as it finishes
        store them

Each group is one task: compile its programs (the caller's `compile_group`,
`sweep.compile_group`), then run them (its `run_group`, `sweep.run_group`),
on its own thread while it holds one of
`group_workers` core slots. Tracing holds Python's lock, but XLA compiles
and runs without it, mostly on one core each, so two groups on two cores
overlap. A group of a tube variant waits for its tube without holding a
slot; the thread that builds the tubes holds one, so on two cores the
tube's rollouts run beside one group's compilation instead of before all
of them. The results are those of running the groups one by one: each
program computes the same numbers whatever runs beside it.

While a group waits or compiles, a ticker thread reports a "compile" event
every COMPILE_TICK_S: which program of how many, its seconds so far, and an
estimate (`programs.cache.expected_seconds`: read back from the cache, as
it was the last time on this machine; else the mean of this run's compiled
groups).

The groups share their demonstrations: they involve no gate, so the first
group that needs them computes them for every seed of the sweep
(`loop.drive.demonstrate_batch`), and each group takes its cells' rows.
They are computed at the width of the sweep's seeds, whatever groups run,
so a group's demonstrations do not depend on its own width and a resumed
sweep computes the same ones.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from typing import Callable, Iterator

COMPILE_TICK_S = 1.0
"""Seconds between two "compile" progress events while a group's programs compile."""


def group_workers(groups: int) -> int:
    """Groups compiled and run at once: one per core, at most 4 (memory) and one per group;
    $TUBEDAGGER_GROUP_WORKERS overrides it."""
    given = os.environ.get("TUBEDAGGER_GROUP_WORKERS")
    if given:
        wanted = int(given) if given.strip().isdigit() else 0
        if wanted < 1:
            raise ValueError(f"TUBEDAGGER_GROUP_WORKERS = {given!r}; allowed: a whole number >= 1")
    else:
        wanted = min(os.cpu_count() or 1, 4)
    return max(1, min(wanted, groups))


class Stopped(Exception):
    """A group's thread left because the sweep ended early."""


class GroupRunner:
    """The groups {(algorithm, variant): cells} of one sweep, started at construction (module docstring)."""

    def __init__(self, config, groups: dict, *, compile_group: Callable, run_group: Callable,
                 report: Callable[[str, dict], None] | None, expert, keep_novices: bool,
                 key_of: Callable[[list], str], building_tubes: bool = False):
        from tubedagger.programs.cache import expected_seconds

        self._config, self._expert, self._keep = config, expert, keep_novices
        self._compile_group, self._run_group = compile_group, run_group
        self._report_fn, self._key_of, self._estimate = report, key_of, expected_seconds
        self._order = list(groups.items())
        self._tubes: dict = {}
        self._tube_ready = {variant: threading.Event() for (_, variant), _ in self._order if variant}
        self._lock = threading.RLock()  # progress events, and a group's "compiled" against the ticker's check
        self._stop = threading.Event()  # set when the sweep ends early (an error, Ctrl-C)
        self._began: dict[int, float] = {}
        self._took: dict[int, float] = {}
        self._cores = threading.Semaphore(group_workers(len(self._order)))
        self._tube_core = building_tubes
        if building_tubes:
            self._cores.acquire()  # the caller's, taken before any group can take it
        # A thread for each group that may wait for its tube too: a waiting thread holds no core.
        waiting = sum(1 for (_, variant), _ in self._order if variant)
        self._pool = ThreadPoolExecutor(group_workers(len(self._order)) + waiting, thread_name_prefix="group")
        # Work `beside` the groups gets a thread of its own: it then waits for a core behind the groups already
        # waiting, not behind every group queued for a thread.
        self._beside_pool = ThreadPoolExecutor(1, thread_name_prefix="beside")
        self._besides: list = []
        self._demonstrations: dict = {}
        self._demonstrations_lock = threading.Lock()
        self._futures = {self._pool.submit(self._task, index): index for index in range(len(self._order))}
        self._ticker = threading.Thread(target=self._tick, name="group-ticker", daemon=True)
        self._ticker.start()

    # -- the caller's side

    def report(self, event: str, info: dict) -> None:
        """Report one progress event (from any thread: events of the groups and the tubes interleave)."""
        if self._report_fn is not None:
            with self._lock:
                self._report_fn(event, info)

    def tubes_built(self) -> None:
        """The caller's thread has built the tubes (`building_tubes`): its core slot goes to the groups."""
        if self._tube_core:
            self._tube_core = False
            self._cores.release()

    def give_tube(self, variant: str, tube, scalars: dict) -> None:
        """The tube of `variant` and its tube/* facts: its groups may start."""
        self._tubes[variant] = (tube, scalars)
        self._tube_ready[variant].set()

    def beside(self, label: str, fn: Callable[[], object]) -> None:
        """Run `fn()` on a core of its own, as a group would (its "task" events name `label`); `results` waits
        for it and raises what it raised."""
        def task():
            with self._cores:
                if self._stop.is_set():
                    raise Stopped
                self.report("task", {"label": label, "state": "running"})
                fn()
                self.report("task", {"label": label, "state": "done"})

        self._besides.append(self._beside_pool.submit(task))

    def results(self) -> Iterator[tuple[dict, list, dict, dict]]:
        """(rows by cell id, cells, kept novices by cell id, datasets by cell id) of each group, as it finishes;
        then waits for the `beside` work."""
        pending = set(self._futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                rows, kept, datasets = future.result()
                yield rows, self._order[self._futures.pop(future)][1], kept, datasets
        for future in self._besides:
            future.result()

    def close(self) -> None:
        """End early: running threads leave at their next iteration (a compile in progress ends first), groups
        not started never start. Not waited for: that would hold Ctrl-C for minutes."""
        self._stop.set()
        self.tubes_built()  # a tube build that failed never gave its core slot back: a woken group needs it
        for event in self._tube_ready.values():
            event.set()
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._beside_pool.shutdown(wait=False, cancel_futures=True)

    # -- the threads' side

    def _label(self, index: int) -> str:
        algorithm, variant = self._order[index][0]
        return algorithm + (f"-{variant}" if variant else "")

    def _total(self, index: int) -> int:
        (algorithm, _), cells = self._order[index]
        return len(cells) * self._config.loop_config(algorithm).iterations

    def _task(self, index: int):
        from tubedagger.programs.cache import record_program_seconds

        (_, variant), cells = self._order[index]
        if variant:
            self._tube_ready[variant].wait()
            if self._stop.is_set():  # woken by `close`: no tube comes (its build failed, or Ctrl-C)
                raise Stopped
        with self._cores:
            if self._stop.is_set():
                raise Stopped
            tube, scalars = self._tubes.get(variant, (None, None))
            self._began[index] = time.perf_counter()
            compiled = self._compile_group(self._config, cells, tube, expert=self._expert, keep_novices=self._keep,
                                           demonstrations=self._demonstrations_of)
            label, total = self._label(index), self._total(index)
            with self._lock:  # no "compile" event of this group after its "group" event
                self._took[index] = time.perf_counter() - self._began[index]
                self.report("group", {"label": label, "cells": len(cells), "total": total,
                                      "compile_seconds": self._took[index]})
            record_program_seconds(self._key_of(cells), self._took[index])
            done = [0]

            def tick():
                if self._stop.is_set():
                    raise Stopped  # leaves the run at the next iteration instead of finishing it
                done[0] += 1
                self.report("iteration", {"label": label, "done": done[0], "total": total})

            kept: dict = {}
            datasets: dict = {}
            rows = self._run_group(self._config, cells, tube, expert=self._expert, tube_scalars=scalars,
                                   iteration_fn=tick, compiled=compiled, novices=kept if self._keep else None,
                                   datasets=datasets)
            return rows, kept, datasets

    def _demonstrations_of(self, program, cells: list):
        """The demonstrations of `cells` (leaves with a leading (C,) axis, one row per cell's seed), computed
        once per `program.demonstrations_id` for every seed of the sweep."""
        import jax
        import numpy as np

        from tubedagger.programs.cache import program_store
        from tubedagger.programs.export import program_key
        from tubedagger.loop import demonstrate_batch

        with self._demonstrations_lock:  # a second group waits for the first's
            if program.demonstrations_id not in self._demonstrations:
                every = [c for _, group in self._order for c in group]
                # Every seed of the sweep, whichever groups run: a resumed sweep computes the same rows.
                seeds = sorted(set(self._config.seeds))
                keys = jax.numpy.stack([jax.random.PRNGKey(seed) for seed in seeds])
                # The cells' ids name the env, the expert and the loop settings the demonstrations close over.
                key = program_key("demonstrations", {"cells": sorted(c.cell_id for c in every),
                                                     "id": list(program.demonstrations_id)})
                rows = demonstrate_batch(program, keys, store=program_store(), key=key)
                self._demonstrations[program.demonstrations_id] = (seeds, rows)
        seeds, rows = self._demonstrations[program.demonstrations_id]
        index = np.array([seeds.index(cell.seed) for cell in cells])
        return None if rows is None else jax.tree_util.tree_map(lambda x: x[index], rows)

    def _tick(self) -> None:
        while not self._stop.wait(COMPILE_TICK_S) and len(self._took) < len(self._order):
            with self._lock:
                self._compiling_events()

    def _compiling_events(self) -> None:
        for index in range(len(self._order)):
            if index in self._took:
                continue
            (_, variant), cells = self._order[index]
            estimate = self._estimate(self._key_of(cells))
            if estimate is None and self._took:
                estimate = sum(self._took.values()) / len(self._took)
            started = self._began.get(index)
            waits = None if started is not None else (
                "tube" if variant and not self._tube_ready[variant].is_set() else "core")
            self.report("compile", {"label": self._label(index), "index": index + 1, "count": len(self._order),
                                    "cells": len(cells), "total": self._total(index), "estimate": estimate,
                                    "elapsed": None if started is None else time.perf_counter() - started,
                                    "waiting": waits})
