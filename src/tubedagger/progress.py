"""Progress displays (rich), fed by callbacks that run outside jit."""

from __future__ import annotations

import contextlib
import math
from typing import Callable, Iterator

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


@contextlib.contextmanager
def training_progress(description: str, total_steps: int) -> Iterator[Callable[[int, dict], None]]:
    """A live bar of env steps with the latest eval reward and the time left.

    Yields a `progress_fn(step, metrics)` for `brax.training.agents.ppo.train`.
    The spinner keeps turning while XLA compiles, before the first report.
    """
    columns = (
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("steps  eval reward {task.fields[reward]}"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task(f"{description} (compiling)", total=total_steps, reward="-")

        def report(step: int, metrics: dict) -> None:
            reward = metrics.get("eval/episode_reward")
            shown = "-" if reward is None or math.isnan(float(reward)) else f"{float(reward):.1f}"
            bar.update(task, completed=min(int(step), total_steps), reward=shown, description=description)

        yield report
        bar.update(task, completed=total_steps)


@contextlib.contextmanager
def tube_progress(description: str, max_samples: int, target: float) -> Iterator[Callable[[int, dict], None]]:
    """A live bar of tube samples with the coverage reached (worst step) against its target.

    Yields a `progress_fn(samples, {"coverage", "worst_step", "batches"})` for
    `tube.gotube.compute_tube`; the bar ends at max_samples or when the
    coverage reaches the target.
    """
    columns = (
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("samples  coverage {task.fields[coverage]} (target {task.fields[target]}) at step {task.fields[step]}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task(f"{description} (compiling)", total=max_samples, coverage="-", target=f"{target:.4f}",
                            step="-")

        def report(samples: int, metrics: dict) -> None:
            bar.update(task, completed=min(int(samples), max_samples), coverage=f"{metrics['coverage']:.4f}",
                       step=str(metrics["worst_step"]), description=description)

        yield report
