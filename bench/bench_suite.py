"""Benchmark: the default test suite (`pytest -q`, as the README runs it) of two code versions, side by side.

Usage:  python bench/bench_suite.py [--before REV] [--after REV] [--rounds N] [--files PATH ...] [--top K]
                                    [--record FILE]

In one run on this machine: each version runs from a worktree of this
repository in a temporary folder (`bench_demo.worktree`), with this venv's
packages and the tree's own `src` first on PYTHONPATH, as a fresh `pytest -q`
process (the tree's own pyproject options: its markers, workers and
distribution). The versions alternate (before, after, before, after, ...) so
that both meet the same machine. Each test session makes its own
compilation cache, so every run is cold.

Printed: each run's wall time, the tests passed / failed, the ratio before /
after per round and of the medians, and the K files that took longest in the
last round of each version (summed test seconds from its junit report,
which under xdist add up across workers). `--record FILE` also writes
them as JSON, with `tubedagger.provenance` (this command, revision, machine).
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_demo import ROOT, worktree  # noqa: E402


def run_suite(tree: Path, report: Path, files: list[str], env: dict) -> tuple[float, str]:
    """Wall seconds of `pytest -q` in `tree` and its last output line (the pass/fail count)."""
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={report}", *files]
    begin = time.perf_counter()
    done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - begin
    lines = [line for line in done.stdout.splitlines() if line.strip()]
    return seconds, (lines[-1] if lines else done.stderr[-500:])


def seconds_per_file(report: Path) -> collections.Counter:
    """{test module: summed seconds of its tests} from a junit report."""
    per_file: collections.Counter = collections.Counter()
    for case in ET.parse(report).iter("testcase"):
        per_file[case.get("classname", "?")] += float(case.get("time", 0.0))
    return per_file


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="HEAD~1", help="the git revision to compare with")
    parser.add_argument("--after", default="HEAD", help="the git revision measured (default: HEAD)")
    parser.add_argument("--rounds", type=int, default=1, help="alternated rounds (each runs both versions)")
    parser.add_argument("--files", nargs="*", default=[], help="test paths instead of the whole default suite")
    parser.add_argument("--top", type=int, default=12, help="how many of the slowest files to list")
    parser.add_argument("--record", type=Path, help="also write the results as JSON to this file (a new file)")
    args = parser.parse_args()
    if args.record is not None and args.record.exists():
        parser.error(f"--record {args.record} exists; choose a new file")
    if args.rounds < 1:
        parser.error(f"--rounds must be at least 1, got {args.rounds}")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "TUBEDAGGER_TEST_CACHE_DIR", "TUBEDAGGER_COMPILATION_CACHE", "XLA_FLAGS")}
    print(f"{os.cpu_count()} cores, load before: {os.getloadavg()[0]:.2f}; {args.before} against {args.after}; "
          f"{args.rounds} round(s); {' '.join(args.files) or 'the default suite'}", flush=True)
    versions = [("before", args.before), ("after", args.after)]
    times: dict[str, list[float]] = {name: [] for name, _ in versions}
    outcomes: dict[str, list[str]] = {name: [] for name, _ in versions}
    slowest: dict[str, list] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = {name: worktree(tmp, name, rev) for name, rev in versions}
        try:
            for round_ in range(args.rounds):
                for name, rev in versions:
                    report = tmp / f"{name}.xml"
                    seconds, outcome = run_suite(trees[name], report, args.files,
                                                 {**env, "PYTHONPATH": str(trees[name] / "src")})
                    times[name].append(seconds)
                    outcomes[name].append(outcome)
                    print(f"round {round_ + 1} {name} ({rev}): {seconds:7.1f} s  {outcome}", flush=True)
                print(f"round {round_ + 1} ratio before / after: {times['before'][-1] / times['after'][-1]:.2f}")
            for name, rev in versions:
                print(f"{name} ({rev}): the {args.top} slowest files, summed test seconds")
                per_file = seconds_per_file(tmp / f"{name}.xml")
                slowest[name] = [[module, round(seconds, 1)] for module, seconds in per_file.most_common(args.top)]
                print(f"  summed over every file: {sum(per_file.values()):.0f} test seconds")
                for module, seconds in slowest[name]:
                    print(f"  {seconds:7.1f}  {module}")
        finally:
            for tree in trees.values():
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
    median = {name: statistics.median(values) for name, values in times.items()}
    print(f"median before {median['before']:.1f} s, after {median['after']:.1f} s, "
          f"ratio {median['before'] / median['after']:.2f}")
    if args.record is not None:
        import json

        from tubedagger.provenance import provenance

        args.record.write_text(json.dumps({"provenance": provenance(), "versions": dict(versions), "seconds": times,
                                           "outcomes": outcomes, "slowest_files": slowest}, indent=1) + "\n")
        print(f"recorded {args.record}")


if __name__ == "__main__":
    main()
