"""Benchmark: the command line's persistent compilation cache (`tubedagger.compile_cache`).

Usage:  python bench/bench_cache.py [--cases vdp2-compute vdp2 ip-order]

Per case, one `tubedagger` command run three times, each in a fresh process:
with the cache off (every compile paid), then twice with a new, empty cache
folder (the first run compiles and writes, the second reads). Printed: the
wall time of each run (process start to exit, imports included, as a user
waits for it) and the ratio off / warm.

Cases: `vdp2-compute`, the `compute_tube` call alone (what
bench/bench_tube.py times) for Van der Pol at the settings below; `vdp2`,
`tubedagger tube compute` for Van der Pol at the tube benchmark's settings (gamma 0.1, mu
1.1, r0 0.01, dt 0.01, 2 s; GoTube took 366 s on this CPU); `ip-order`, the
inverted_pendulum expert's 1000-step tube under the order bound.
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
    "from tubedagger.compile_cache import enable_compilation_cache\n"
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

CASES = {
    "vdp2-compute": None,
    "vdp2": ["tube", "compute", "--system", "van_der_pol", "--gamma", "0.1", "--mu", "1.1", "--radius", "0.01",
             "--dt", "0.01", "--duration", "2", "--bound", "lipschitz", "--statement", "per-step",
             "--initial-set", "sphere"],
    "ip-order": ["tube", "compute", "--env", "inverted_pendulum", "--bound", "order"],
}


def timed_run(args: list[str] | None, out: Path, cache: str) -> float:
    """Seconds of one `tubedagger ARGS --out OUT` in a fresh process with TUBEDAGGER_COMPILATION_CACHE=cache
    (args None: the `compute_tube` call of VDP2_COMPUTE alone, as that script measures it)."""
    env = {**os.environ, "TUBEDAGGER_COMPILATION_CACHE": cache}
    if args is None:
        command = [sys.executable, "-c", VDP2_COMPUTE]
    else:
        command = [sys.executable, "-m", "tubedagger.cli", *args, "--out", str(out)]
    start = time.perf_counter()
    result = subprocess.run(command, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed:\n{result.stderr[-2000:]}")
    return float(result.stdout.split()[-1]) if args is None else seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()
    print("| case | cache off [s] | first run, empty cache [s] | second run, warm cache [s] | off / warm |")
    print("|---|---|---|---|---|")
    for name in args.cases:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            off = timed_run(CASES[name], tmp / "off.npz", "off")
            first = timed_run(CASES[name], tmp / "first.npz", str(tmp / "cache"))
            warm = timed_run(CASES[name], tmp / "warm.npz", str(tmp / "cache"))
        print(f"| {name} | {off:.1f} | {first:.1f} | {warm:.1f} | {off / warm:.2f} |", flush=True)


if __name__ == "__main__":
    main()
