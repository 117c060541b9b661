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


@contextlib.contextmanager
def sweep_progress(description: str) -> Iterator[Callable[[str, dict], None]]:
    """Live bars for a sweep: the tube's samples, then each group's iterations.

    Yields the `progress(event, info)` callback of `experiments.sweep.run_sweep`.
    Each stage also logs one line when it starts and ends, so a log file (no
    terminal) still shows progress.
    """
    columns = (SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[info]}"), TimeElapsedColumn())
    with Progress(*columns, transient=False) as bar:
        tasks: dict[str, int] = {}
        bar.console.log(f"{description}: started")

        def progress(event: str, info: dict) -> None:
            if event == "tube":
                name = f"tube ({info['variant']})"
                if name not in tasks:
                    tasks[name] = bar.add_task(name, total=None, info="")
                bar.update(tasks[name], completed=info["samples"],
                           info=f"{info['samples']} samples, coverage {info['coverage']:.3f} at step {info['worst_step']}")
            elif event == "group":
                tasks[info["label"]] = bar.add_task(f"{info['label']} (compiling)", total=info["total"],
                                                    info=f"{info['cells']} runs in one vmapped program")
                bar.console.log(f"{info['label']}: {info['cells']} runs, compiling")
            elif event == "iteration":
                task = tasks[info["label"]]
                bar.update(task, completed=info["done"], description=info["label"])
                if info["done"] == info["total"]:
                    bar.console.log(f"{info['label']}: done")
            elif event == "tube done":  # a stored tube reports no samples: the bar still ends
                name = f"tube ({info['variant']})"
                if name not in tasks:
                    tasks[name] = bar.add_task(name, total=None, info="loaded")
                done = max(info["samples"], 1)
                bar.update(tasks[name], total=done, completed=done)
                bar.stop_task(tasks[name])
            elif event == "warning":
                bar.console.log(f"warning: tube {info['variant']}: {info['message']}")
            elif event == "cell":
                pass

        yield progress
