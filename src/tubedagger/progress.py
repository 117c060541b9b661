"""Progress displays (rich), fed by callbacks that run outside jit.

On a terminal each display is a live bar. Anywhere else (a pipe, a log
file, CI) a live bar prints nothing until it ends, so every display also
writes plain, timestamped lines there: one when a stage starts, at most one
every `PLAIN_EVERY_S` seconds while it runs, and one when it ends.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from typing import Callable, Iterator

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

PLAIN_EVERY_S = 10.0
"""Seconds between two plain progress lines of one stage (off a terminal)."""



def counted(count: int, noun: str) -> str:
    """"1 run", "5 runs": a count with its noun in the right number (nouns that take an s)."""
    return f"{count:,} {noun}{'s' if count != 1 else ''}"

def _console() -> Console:
    # log_path=False: no "progress.py:NN" after every logged line.
    return Console(log_path=False, highlight=False, file=sys.stdout)


def say(console: Console, text: str) -> None:
    """One logged line, taken literally: rich's log on a terminal, a plain timestamped line elsewhere."""
    if console.is_terminal:
        console.log(escape(text))
    else:
        print(f"[{time.strftime('%H:%M:%S')}] {text}", file=console.file, flush=True)


def _progress(columns, console: Console) -> Progress:
    # Off a terminal the plain lines say it all: no bar (it would print once, at its end, cut to 80 columns).
    return Progress(*columns, transient=False, console=console, disable=not console.is_terminal)


class _Plain:
    """Plain progress lines for a console that is not a terminal, at most one per stage every PLAIN_EVERY_S."""

    def __init__(self, console: Console):
        self.console = console
        self.on = not console.is_terminal
        self.last: dict[str, float] = {}

    def line(self, stage: str, text: str, *, force: bool = False) -> None:
        if not self.on:
            return
        now = time.monotonic()
        if force or now - self.last.get(stage, -math.inf) >= PLAIN_EVERY_S:
            self.last[stage] = now
            say(self.console, text)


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
    console = _console()
    plain = _Plain(console)
    with _progress(columns, console) as bar:
        task = bar.add_task(escape(f"{description} (compiling)"), total=total_steps, reward="-")
        plain.line(description, f"{description}: compiling", force=True)

        def report(step: int, metrics: dict) -> None:
            reward = metrics.get("eval/episode_reward")
            shown = "-" if reward is None or math.isnan(float(reward)) else f"{float(reward):.1f}"
            done = min(int(step), total_steps)
            bar.update(task, completed=done, reward=shown, description=escape(description))
            plain.line(description, f"{description}: {done}/{total_steps} steps, eval reward {shown}",
                       force=done >= total_steps)

        yield report
        bar.update(task, completed=total_steps)


@contextlib.contextmanager
def tube_progress(description: str, max_samples: int, target: float,
                  measure: str) -> Iterator[Callable[[int, dict], None]]:
    """A live bar of tube samples with the value reached (worst step) against what is needed.

    `measure` names the value, as `tube.gotube.measure_words` does (a batch's report may name it too, as
    `compute_tube`'s do): for the order-statistic bound it is the confidence of the claim, not a share of
    trajectories covered.

    Yields a `progress_fn(samples, {"coverage", "worst_step", "batches"})` for
    `tube.gotube.compute_tube`. When the block ends (the tube is done, or
    gave up at max_samples) the bar ends at the samples drawn: its total
    becomes that count, so it never ends part-way.
    """
    columns = (
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("samples  {task.fields[measure]}: {task.fields[coverage]} (needed {task.fields[target]}) at step "
                   "{task.fields[step]}"),
        TimeElapsedColumn(),
    )
    console = _console()
    plain = _Plain(console)
    state = {"samples": 0, "coverage": "-", "step": "-", "measure": measure}
    with _progress(columns, console) as bar:
        task = bar.add_task(escape(f"{description} (compiling)"), total=max_samples, coverage="-",
                            target=f"{target:.4f}", step="-", measure=escape(measure))
        plain.line(description, f"{description}: compiling (at most {max_samples} samples, {measure}: needed "
                                f"{target:.4f})", force=True)

        def report(samples: int, metrics: dict) -> None:
            state.update(samples=min(int(samples), max_samples), coverage=f"{metrics['coverage']:.4f}",
                         step=str(metrics["worst_step"]), measure=metrics.get("measure", state["measure"]))
            bar.update(task, completed=state["samples"], coverage=state["coverage"], step=state["step"],
                       measure=escape(state["measure"]), description=escape(description))
            plain.line(description, f"{description}: {state['samples']} samples, {state['measure']}: "
                                    f"{state['coverage']} (needed {target:.4f}) at step {state['step']}")

        yield report
        done = max(state["samples"], 1)
        bar.update(task, total=done, completed=done, description=escape(description))
        plain.line(description, f"{description}: done, {state['samples']} samples, {state['measure']}: "
                                f"{state['coverage']} (needed {target:.4f})", force=True)


def compiling_words(info: dict) -> str:
    """'compiling program 2 of 6: 41 s (about 300 s)' from a sweep's "compile" event (elapsed None: queued, for
    its tube when info["waiting"] is "tube", else for a core)."""
    head = f"compiling program {info['index']} of {info['count']}"
    if info.get("elapsed") is None:
        return f"{head}: waiting for its tube" if info.get("waiting") == "tube" else \
            f"{head}: waiting for a compile thread"
    estimate = info.get("estimate")
    return f"{head}: {info['elapsed']:.0f} s" + (f" (about {estimate:.0f} s)" if estimate else "")


@contextlib.contextmanager
def sweep_progress(description: str) -> Iterator[Callable[[str, dict], None]]:
    """Live bars for a sweep: the tube's samples, then each group's iterations.

    Yields the `progress(event, info)` callback of `experiments.sweep.run_sweep`.
    Nothing shows until the first event, so a sweep refused while it is
    validated prints only its error. Each stage also logs one line when it
    starts and ends, and off a terminal plain lines while it runs.
    """
    columns = (SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[info]}"), TimeElapsedColumn())
    console = _console()
    plain = _Plain(console)
    bar = _progress(columns, console)
    tasks: dict[str, int] = {}
    started = [False]

    def log(text: str) -> None:
        say(console, text)

    def progress(event: str, info: dict) -> None:
        if not started[0]:
            started[0] = True
            bar.start()
            log(f"{description}: started")
        if event == "tube":
            name = f"tube ({info['variant']})"
            if name not in tasks:
                tasks[name] = bar.add_task(escape(name), total=None, info="")
            text = (f"{info['samples']} samples, {info.get('measure', 'coverage')}: {info['coverage']:.3f} at step "
                    f"{info['worst_step']}")
            bar.update(tasks[name], completed=info["samples"], info=escape(text))
            plain.line(name, f"{name}: {text}")
        elif event == "compile":
            label = info["label"]
            text = compiling_words(info)
            if label not in tasks:
                tasks[label] = bar.add_task(escape(f"{label} (compiling)"), total=info["total"], info=escape(text))
                log(f"{label}: {counted(info['cells'], 'run')}, {text}")
            else:
                bar.update(tasks[label], info=escape(text))
                if info.get("elapsed") is not None:  # a queued program's "waiting" is logged once, not every tick
                    plain.line(label, f"{label}: {text}")
        elif event == "group":
            text = f"{counted(info['cells'], 'run')} in one vmapped batch, compiled in {info['compile_seconds']:.0f} s"
            if info["label"] not in tasks:
                tasks[info["label"]] = bar.add_task(escape(info["label"]), total=info["total"], info=escape(text))
            bar.update(tasks[info["label"]], description=escape(info["label"]), info=escape(text))
            log(f"{info['label']}: {text}, running")
        elif event == "iteration":
            task = tasks[info["label"]]
            bar.update(task, completed=info["done"], description=escape(info["label"]))
            if info["done"] == info["total"]:
                log(f"{info['label']}: done")
            else:
                plain.line(info["label"], f"{info['label']}: {info['done']}/{info['total']} iterations")
        elif event == "tube done":  # a stored tube reports no samples: the bar still ends
            name = f"tube ({info['variant']})"
            if name not in tasks:
                tasks[name] = bar.add_task(escape(name), total=None, info="loaded")
            done = max(info["samples"], 1)
            bar.update(tasks[name], total=done, completed=done)
            bar.stop_task(tasks[name])
            log(f"{name}: done" + (f", {info['samples']} samples" if info["samples"] else " (stored)"))
        elif event == "warning":
            log(f"warning: tube {info['variant']}: {info['message']}")
        elif event == "task":  # the caller's work beside the groups
            log(f"{info['label']}: {info['state']}")
        elif event == "cell":
            pass

    try:
        yield progress
    finally:
        if started[0]:
            bar.stop()
