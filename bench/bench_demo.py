"""Benchmark: the whole `tubedagger demo` process, before and after `loop.drive`, cold and warm, side by side.

Usage:  python bench/bench_demo.py [--before REV] [--rounds 1] [--skip-before]

In one run on this machine, each a fresh process, as a user types it:

1. before: `tubedagger demo` of git revision REV (default 117a41b, the
   one-program loop whose progress bar was a host callback), from a
   worktree of this repository in a temporary folder, with this venv's
   packages; compilation cache off (its loop programs could not be cached);
2. cold: this checkout's `tubedagger demo` with a new, empty compilation cache;
3. warm: the same command again with that cache.

Printed: the wall time of each (process start to exit) and the ratios,
then both runs' per-algorithm results (runs solved, medians of switches and
expert actions until solved, mean best reward), to show whether the numbers
changed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = "import sys; from tubedagger.cli import main; sys.exit(main())"
"""The `tubedagger` entry point, run from whatever tree PYTHONPATH names first."""


def _timed(command: list[str], env: dict, cwd: Path) -> float:
    begin = time.perf_counter()
    done = subprocess.run(command, env=env, cwd=cwd, capture_output=True, text=True)
    seconds = time.perf_counter() - begin
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return seconds


def _summary(run_dir: Path) -> str:
    import pandas as pd

    from tubedagger.experiments.store import ResultsStore

    rows = ResultsStore(run_dir).read()
    runs = rows.groupby("cell_id").last()
    lines = []
    for algorithm, group in runs.groupby("algorithm"):
        solved = group[group["run/solved"] > 0]
        lines.append(f"  {algorithm:9s} solved {len(solved)}/{len(group)}  switches "
                     f"{solved['run/switches_until_solved'].median():7.1f}  expert actions "
                     f"{solved['run/expert_actions_until_solved'].median():7.1f}  best reward "
                     f"{group['run/best_eval_reward'].mean():7.1f}")
    return "\n".join(lines) if lines else str(pd.DataFrame())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="117a41b", help="the git revision to compare with")
    parser.add_argument("--skip-before", action="store_true", help="only this checkout, cold and warm")
    args = parser.parse_args()
    exe = Path(sys.executable).parent / "tubedagger"
    base = {k: v for k, v in os.environ.items() if k not in ("TUBEDAGGER_COMPILATION_CACHE", "PYTHONPATH")}
    print(f"{os.cpu_count()} cores, load before: {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        times = {}
        if not args.skip_before:
            tree = tmp / "before"
            subprocess.run(["git", "worktree", "add", "--detach", str(tree), args.before], cwd=ROOT, check=True,
                           capture_output=True)
            try:
                env = {**base, "TUBEDAGGER_COMPILATION_CACHE": "off", "PYTHONPATH": str(tree / "src")}
                times["before (cache off)"] = _timed([sys.executable, "-c", CLI, "demo", "--out",
                                                      str(tmp / "demo-before")], env, tree)
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
        env = {**base, "TUBEDAGGER_COMPILATION_CACHE": str(tmp / "cache")}
        times["cold (empty cache)"] = _timed([str(exe), "demo", "--out", str(tmp / "demo-cold")], env, ROOT)
        times["warm (same cache)"] = _timed([str(exe), "demo", "--out", str(tmp / "demo-warm")], env, ROOT)
        for name, seconds in times.items():
            print(f"{name:20s} {seconds:7.1f} s")
        if "before (cache off)" in times:
            before = times["before (cache off)"]
            print(f"ratio before / cold: {before / times['cold (empty cache)']:.2f}, "
                  f"before / warm: {before / times['warm (same cache)']:.2f}")
        for name in ("demo-before", "demo-cold", "demo-warm"):
            folder = tmp / name / "run" if (tmp / name / "run").is_dir() else tmp / name
            if (folder / "store.json").is_file():
                print(f"{name}:\n{_summary(folder)}")


if __name__ == "__main__":
    main()
