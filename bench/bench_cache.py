"""Benchmark: the command line's persistent compilation cache (`tubedagger.programs.cache`).

Usage:  python bench/bench_cache.py [--cases vdp2-compute vdp2 ip-order]
        python bench/bench_cache.py --before REV [--rounds 3]

Per case, one `tubedagger` command run three times, each in a fresh process:
with the cache off (every compile paid), then twice with a new, empty cache
folder (the first run compiles and writes, the second reads). Printed: the
wall time of each run (process start to exit, imports included, as a user
waits for it) and the ratio off / warm.

Also printed: the bytes the warm run wrote to stderr (XLA's loader printed
~1.8 KB per cached program on AVX-512 hosts before the cache got its per-CPU
folder and quiet log level; see `tubedagger.programs.cache`).

Cases: `nav2d-sweep`, `tubedagger sweep` of one group of 4 nav2d cells (2
iterations), progress bar included: its loop programs (`loop.drive`) carry
no host callback, so the warm run reads them from the cache (before
`loop.drive` the bar was a `jax.debug.callback` inside the one loop program,
which XLA never caches); `vdp2-compute`, the `compute_tube` call alone (what
bench/bench_tube.py times) for Van der Pol at the settings below; `vdp2`,
`tubedagger tube compute` for Van der Pol at the tube benchmark's settings (gamma 0.1, mu
1.1, r0 0.01, dt 0.01, 2 s; GoTube took 366 s on this CPU); `ip-order`, the
inverted_pendulum expert's 1000-step tube under the order bound.

`--before REV`: the warm `nav2d-sweep` of git revision REV (a worktree in a
temporary folder, this venv's packages) and of this checkout side by side:
each warms its own cache folder once, then the two alternate for
`--rounds` fresh processes each; printed: every time and the ratio of the
medians.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# compute_tube alone (what bench_tube times), in a fresh process; the script prints its seconds.
VDP2_COMPUTE = (
    "import sys, time\n"
    "from tubedagger.programs.cache import enable_compilation_cache\n"
    "enable_compilation_cache()\n"
    "import jax\n"
    "from tubedagger.tube.gotube import GoTubeConfig, compute_tube\n"
    "from tubedagger.tube.systems import van_der_pol\n"
    "start = time.perf_counter()\n"
    "compute_tube(van_der_pol(duration=2.0, dt=0.01), GoTubeConfig(gamma=0.1, mu=1.1, radius=0.01, "
    "bound='lipschitz', statement='per-step', initial_set='sphere'),"
    " key=jax.random.PRNGKey(0))\n"
    "print(time.perf_counter() - start)\n"
)

SWEEP_TOML = """
name = "bench"
env = "nav2d"
seeds = [0, 1]
algorithms = ["distance"]
[thresholds]
distance = [[0.1, 0.5], [0.5, 1.0]]
[loop]
iterations = 2
eval_episodes = 2
train_steps = 30
expert_episodes = 1
"""

CASES = {
    "nav2d-sweep": "sweep",
    "vdp2-compute": None,
    "vdp2": ["tube", "compute", "--system", "van_der_pol", "--gamma", "0.1", "--mu", "1.1", "--radius", "0.01",
             "--dt", "0.01", "--duration", "2", "--bound", "lipschitz", "--statement", "per-step",
             "--initial-set", "sphere"],
    "ip-order": ["tube", "compute", "--env", "inverted_pendulum", "--bound", "order"],
}


def timed_run(args: list[str] | str | None, out: Path, cache: str) -> tuple[float, int]:
    """(seconds, stderr bytes) of one `tubedagger ARGS --out OUT` in a fresh process with
    TUBEDAGGER_COMPILATION_CACHE=cache (args None: the `compute_tube` call of VDP2_COMPUTE alone, as that
    script measures it; "sweep": `tubedagger sweep SWEEP_TOML OUT`)."""
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    env["TUBEDAGGER_COMPILATION_CACHE"] = cache
    if args is None:
        command = [sys.executable, "-c", VDP2_COMPUTE]
    elif args == "sweep":
        (out.parent / "bench.toml").write_text(SWEEP_TOML)
        command = [sys.executable, "-m", "tubedagger.cli", "sweep", str(out.parent / "bench.toml"), str(out)]
    else:
        command = [sys.executable, "-m", "tubedagger.cli", *args, "--out", str(out)]
    start = time.perf_counter()
    result = subprocess.run(command, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed:\n{result.stderr[-2000:]}")
    return (float(result.stdout.split()[-1]) if args is None else seconds), len(result.stderr.encode())


def warm_sweep_side_by_side(before: str, rounds: int) -> None:
    """The warm nav2d sweep of revision `before` and of this checkout, alternated (see module docstring)."""
    import statistics

    from bench_demo import CLI  # the entry point run from whatever tree PYTHONPATH names first

    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tree = tmp / "before"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), before], cwd=root, check=True,
                       capture_output=True)
        try:
            (tmp / "bench.toml").write_text(SWEEP_TOML)
            sources = {"before": tree / "src", "this checkout": root / "src"}
            times = {name: [] for name in sources}
            for round_ in range(rounds + 1):  # round 0 fills each cache folder
                for name, src in sources.items():
                    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
                    env.update(TUBEDAGGER_COMPILATION_CACHE=str(tmp / f"cache-{src.parent.name}"),
                               PYTHONPATH=str(src))
                    out = tmp / f"out-{src.parent.name}-{round_}"
                    start = time.perf_counter()
                    done = subprocess.run([sys.executable, "-c", CLI, "sweep", str(tmp / "bench.toml"), str(out)],
                                          env=env, capture_output=True, text=True)
                    if done.returncode != 0:
                        raise SystemExit(f"{name}: sweep failed:\n{done.stderr[-2000:]}")
                    if round_:
                        times[name].append(time.perf_counter() - start)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=root, capture_output=True)
    for name, values in times.items():
        print(f"{name:14s} warm nav2d sweep [s]: {', '.join(f'{v:.2f}' for v in values)}")
    ratio = statistics.median(times["before"]) / statistics.median(times["this checkout"])
    print(f"before {before} / this checkout (medians): {ratio:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--before", default=None, help="a git revision: its warm nav2d sweep beside this checkout's")
    parser.add_argument("--rounds", type=int, default=3, help="with --before: processes per version")
    args = parser.parse_args()
    if args.before is not None:
        warm_sweep_side_by_side(args.before, args.rounds)
        return
    print("| case | cache off [s] | first run, empty cache [s] | second run, warm cache [s] | off / warm "
          "| warm stderr [bytes] |")
    print("|---|---|---|---|---|---|")
    for name in args.cases:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            off, _ = timed_run(CASES[name], tmp / "off.npz", "off")
            first, _ = timed_run(CASES[name], tmp / "first.npz", str(tmp / "cache"))
            warm, noise = timed_run(CASES[name], tmp / "warm.npz", str(tmp / "cache"))
        print(f"| {name} | {off:.1f} | {first:.1f} | {warm:.1f} | {off / warm:.2f} | {noise} |", flush=True)


if __name__ == "__main__":
    main()
