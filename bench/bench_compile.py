"""Benchmark: where a loop program's time goes, the one-program run against the host-driven batch.

Usage:  python bench/bench_compile.py [--algorithms tube lazy distance ensemble dagger bc] [--quick]

For each algorithm of the demo (`experiments.demo.demo_config`: inverted_pendulum,
5 seeds, 8 iterations, the chosen tube), in this one process with the
persistent compilation cache off, side by side:

- whole: `jax.jit(jax.vmap(make_run(...)))` of the group, as the sweep ran it
  before `loop.drive`: trace (Python), lower (to StableHLO) and XLA compile
  seconds, run seconds (every iteration computed, masked ones included);
- driven: `loop.drive.compile_batch` of the same group: lower + compile
  seconds of each of its three programs (start, iterate, finish), and the
  run seconds (iterations called from the host, stopped ones skipped);
- the `while` loops of the whole lowered program (`stablehlo.while` ops in
  its text) and the size of that text.

The two runs' metrics are compared (identical on one machine: printed as
the largest absolute difference). `--quick` runs the demo's nav2d smoke
config instead.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("TUBEDAGGER_COMPILATION_CACHE", "off")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from tubedagger.experiments.demo import demo_config  # noqa: E402


def _group(config, algorithm, tube_dir):
    from tubedagger.envs.registry import env_spec
    from tubedagger.experiments.sweep import _tube_for, plan
    from tubedagger.experiments.expert_tube import resolve_expert

    resolved = resolve_expert(config.env, config.expert)
    cells = [c for c in plan(config, resolved.sha256) if c.algorithm == algorithm]
    tube = None
    if cells[0].variant:
        horizon = config.loop.episode_length or env_spec(config.env).episode_length
        tube, _ = _tube_for(config, resolved, cells[0].variant, tube_dir, horizon, None)
    return resolved.expert, cells, tube


def _whiles(lowered) -> tuple[int, int]:
    text = lowered.as_text()
    return text.count("stablehlo.while"), len(text)


def measure(config, algorithm, tube_dir) -> dict:
    from tubedagger.experiments.sweep import compile_group
    from tubedagger.experts.train import expert_env
    from tubedagger.loop import LoopParams, RunParams, get_algorithm, make_run, stack

    expert, cells, tube = _group(config, algorithm, tube_dir)
    entry = get_algorithm(algorithm)
    gate = entry.make_gate(config.options.get(algorithm), tube=tube)
    run = make_run(expert_env(expert), expert, gate=gate, config=config.loop_config(algorithm))
    params = stack([RunParams(gate=entry.params(**c.params), loop=LoopParams(**config.loop_params)) for c in cells])
    keys = jax.numpy.stack([jax.random.PRNGKey(c.seed) for c in cells])
    row = {"algorithm": algorithm, "cells": len(cells)}

    begin = time.perf_counter()
    traced = jax.jit(jax.vmap(run)).trace(keys, params)
    row["whole trace"] = time.perf_counter() - begin
    begin = time.perf_counter()
    lowered = traced.lower()
    row["whole lower"] = time.perf_counter() - begin
    row["whole whiles"], row["whole text"] = _whiles(lowered)
    begin = time.perf_counter()
    compiled = lowered.compile()
    row["whole compile"] = time.perf_counter() - begin
    begin = time.perf_counter()
    whole = jax.device_get(compiled(keys, params))
    row["whole run"] = time.perf_counter() - begin

    seconds = {}
    group = compile_group(config, cells, tube, expert=expert, on_compile=lambda n, s: seconds.__setitem__(n, s))
    row.update({f"driven {name}": value for name, value in seconds.items()})
    begin = time.perf_counter()
    driven = group.batch.run(group.keys, group.params)
    row["driven run"] = time.perf_counter() - begin
    diffs = [np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)), initial=0.0)
             for a, b in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves(driven))]
    row["max |diff|"] = float(np.nanmax(diffs))
    row["iterations used"] = float(np.mean(driven["run/iterations_used"]))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", nargs="+", default=["tube", "lazy", "distance", "ensemble", "dagger", "bc"])
    parser.add_argument("--quick", action="store_true", help="the demo's nav2d smoke config")
    args = parser.parse_args()
    import tempfile
    from pathlib import Path

    config = demo_config(quick=args.quick)
    print(f"{config.env}, {len(config.seeds)} seeds, {config.loop.iterations} iterations; jax {jax.__version__}, "
          f"{os.cpu_count()} cores; compilation cache off")
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(config, a, Path(tmp)) for a in args.algorithms]
    import pandas as pd

    frame = pd.DataFrame(rows).set_index("algorithm")
    frame["whole total"] = frame[["whole trace", "whole lower", "whole compile", "whole run"]].sum(axis=1)
    driven = [c for c in frame.columns if c.startswith("driven ")]
    frame["driven total"] = frame[driven].sum(axis=1)
    frame["total ratio"] = frame["whole total"] / frame["driven total"]
    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.float_format", "{:.3g}".format):
        print(frame.T.to_string())


if __name__ == "__main__":
    main()
