"""Benchmark: XLA:CPU's LLVM optimization level, 2 (XLA's default) against 1 (the command's), side by side.

Usage:  python bench/bench_xla_level.py [--algorithms lazy tube ...] [--rounds N] [--levels 2 1]

Each measurement is a fresh process with the compilation cache off and
XLA_FLAGS=--xla_backend_optimization_level=L, the levels alternated round by
round so that both meet the same machine. A process measures, for each
algorithm, the demo's group (`experiments.demo.demo_config`: inverted_pendulum,
5 seeds, 8 iterations at most) as the sweep runs it (`experiments.sweep.compile_group`
and `run_group`): the seconds each of its programs took to be ready (trace,
lower, compile) and the run's seconds; and the demo's tube build where an
algorithm needs it (`sweep._tube_for`: its probe, calibration and counted
batch of noisy 1000-step episodes), which is mostly running.

Printed: one row per process (seconds; and each algorithm's runs solved,
median switches and expert actions until solved, which need not be equal
across levels: the floats may differ in the last bits, which 1000-step
episodes amplify) and the ratio level 2 / level 1 of each time's median.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

CHILD = "--child"


def child(algorithms: list[str]) -> dict:
    """One process's measurements (run with the level already in XLA_FLAGS)."""
    import tempfile

    import numpy as np

    from tubedagger.experiments.demo import demo_config
    from tubedagger.experiments.expert_tube import resolve_expert
    from tubedagger.experiments.sweep import _tube_for, compile_group, plan, run_group

    config = demo_config()
    resolved = resolve_expert(config.env, config.expert)
    cells = plan(config, resolved.sha256)
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tubes: dict = {}
        for algorithm in algorithms:
            group = [c for c in cells if c.algorithm == algorithm]
            variant = group[0].variant
            if variant and variant not in tubes:
                begin = time.perf_counter()
                the_tube, info = _tube_for(config, resolved, variant, Path(tmp), 1000, None)
                out["tube build"] = time.perf_counter() - begin
                tubes[variant] = (the_tube, info.scalars)
            the_tube, scalars = tubes.get(variant, (None, None))
            begin = time.perf_counter()
            compiled = compile_group(config, group, the_tube, expert=resolved.expert)
            out[f"{algorithm} ready"] = time.perf_counter() - begin
            begin = time.perf_counter()
            rows = run_group(config, group, the_tube, expert=resolved.expert, tube_scalars=scalars, compiled=compiled)
            out[f"{algorithm} run"] = time.perf_counter() - begin
            last = [frame.iloc[-1] for frame in rows.values()]
            solved = [r for r in last if r["run/solved"] > 0]
            out[f"{algorithm} solved"] = float(len(solved))
            out[f"{algorithm} switches"] = float(np.median([r["run/switches_until_solved"] for r in solved] or [np.nan]))
            out[f"{algorithm} expert actions"] = float(
                np.median([r["run/expert_actions_until_solved"] for r in solved] or [np.nan]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", nargs="+", default=["lazy", "tube"])
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--levels", nargs=2, type=int, default=[2, 1], help="the two LLVM levels compared")
    args = parser.parse_args()
    base = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    base["TUBEDAGGER_COMPILATION_CACHE"] = "off"
    print(f"{os.cpu_count()} cores, load before: {os.getloadavg()[0]:.2f}; levels {args.levels}, "
          f"{args.rounds} round(s), compilation cache off", flush=True)
    rows: dict[int, list[dict]] = {level: [] for level in args.levels}
    for _ in range(args.rounds):
        for level in args.levels:
            env = {**base, "XLA_FLAGS": f"--xla_backend_optimization_level={level}"}
            command = [sys.executable, __file__, CHILD, json.dumps(args.algorithms)]
            done = subprocess.run(command, env=env, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"level {level} failed:\n{done.stderr[-3000:]}")
            row = json.loads(done.stdout.strip().splitlines()[-1])
            rows[level].append(row)
            print(f"level {level}: " + ", ".join(f"{k} {v:.1f}" for k, v in row.items()), flush=True)
    high, low = args.levels
    for column in rows[high][0]:
        if column.endswith(("solved", "switches", "expert actions")):
            continue
        a = statistics.median(r[column] for r in rows[high])
        b = statistics.median(r[column] for r in rows[low])
        print(f"{column:24s} level {high} {a:7.1f} s, level {low} {b:7.1f} s, ratio {a / b:.2f}")


if __name__ == "__main__":
    if sys.argv[1:2] == [CHILD]:
        print(json.dumps(child(json.loads(sys.argv[2]))))
    else:
        main()
