"""Benchmark: the paper's main tables, with the paper authors' own experts.

Usage:  python bench/bench_paper.py [--envs inverted_pendulum ...] [--budget cpu|paper]
                                    [--anchors DIR] [--out DIR]
                                    [--tube-noise SIGMA] [--tube-statement joint|per-step]
                                    [--tube-quantile claim|max] [--tube-space obs|obs+action|state]
                                    [--algorithms tube distance ...]

For each env (inverted_pendulum, inverted_double_pendulum, halfcheetah, ant
by default) this runs a sweep (`tubedagger.experiments.run_sweep`) with the
expert from the anchor folder (`../shared/anchor-experts/generalized/<env>.ckpt`,
the Brax pickles the paper's first author trained; an env whose file is
absent is skipped with a message), then prints, next to the paper's figures:

* evaluation reward of the novice (median ± std over 5 seeds, at the best
  thresholds: tables "Comparison of evaluation rewards");
* context switches until solved (mean ± std over the solved runs, with
  the count solved; the paper's main table "mean number of context switches");
* expert actions until solved (the appendix table);

and the wall time of each sweep. The paper's "LazyDAgger" column is its
threshold sweep on the distance to the expert's action (its appendix tables
say "distance expert"), which is the `distance` gate here; LazyDAgger with
its doubt classifier (`lazy`, reference defaults) is printed as an extra row.

Budgets. `paper`: the env's preset (the paper's threshold grids, both tube
variants, 5 seeds; 10 iterations for inverted_pendulum, 20 otherwise).
`cpu` (the default; what a 2-core machine finishes in about an hour): 5
seeds; on inverted_pendulum and inverted_double_pendulum the full grids,
both tube variants and 10 iterations; on halfcheetah and ant the tube over
observations only and one threshold pair per algorithm (the paper's best: (0.1, 1) for the distance expert,
(0.5, 0.8) for the tube), fewer iterations and evaluation episodes there.
Tubes use the GoTube defaults (reset distribution, joint order bound) with
the loop's noise σ on the expert's executed actions (our choice; the
paper's tube of the deterministic expert is `--tube-noise 0`, which the cpu
budget's run folder then names: `<env>-cpu-tube-noise-0`; `--tube-statement
per-step` and `--algorithms` (a subset) are named in the folder too).
Columns follow the paper's quantities: the best evaluation reward over
training, and iterations until solved facing the paper's "expert actions
until solved" (our env-step count in its own column).
The sweeps are resumable: rerunning with the same --out reuses finished
cells (wall times then count only the new ones).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from tubedagger.experiments import PRESETS, SweepConfig, TubeSettings, run_sweep
from tubedagger.experiments.config import PAPER_DISTANCE_GRID, PAPER_TUBE_GRID
from tubedagger.experiments.report import best_thresholds, final_rows
from tubedagger.experiments.store import ResultsStore
from tubedagger.loop import LoopParams

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_ANCHORS = ROOT.parent / "shared" / "anchor-experts" / "generalized"
ENVS = ("inverted_pendulum", "inverted_double_pendulum", "halfcheetah", "ant")

# The paper's tables (columns LazyDAgger = its distance-expert sweep, EnsembleDAgger, TubeDAgger).
PAPER_REWARD = {
    "ant": ("8013.5 ± 103.4", "8065.5 ± 38.7", "7739.5 ± 139.3"),
    "halfcheetah": ("10197.0 ± 403.7", "10789.8 ± 111.3", "9134.7 ± 732.2"),
    "inverted_double_pendulum": ("8651.5 ± 615.5", "8665.6 ± 503.9", "9359.6 ± 377.5"),
    "inverted_pendulum": ("1000.0 ± 0.0", "1000.0 ± 0.0", "1000.0 ± 0.0"),
}
PAPER_SWITCHES_MAIN = {
    "ant": ("242.0 ± 201.0", "219.8 ± 54.9", "186.5 ± 34.9"),
    "halfcheetah": ("536.2 ± 357.2", "109.2 ± 131.5", "84.0 ± 4.2"),
    "inverted_double_pendulum": ("2327.2 ± 1214.4", "0.0 ± 0.0", "0.0 ± 0.0"),
    "inverted_pendulum": ("1426.4 ± 221.4", "283.6 ± 58.0", "31.6 ± 14.5"),
}
PAPER_SWITCHES_APPENDIX = {
    "ant": ("171.5 ± 186.6", "235.0 ± 27.6", "10.0 ± 6.2"),
    "halfcheetah": ("316.0 ± 151.1", "66.0 ± 34.0", "30.5 ± 7.2"),
    "inverted_double_pendulum": ("118.0 ± 186.1", "188.0 ± 1.6", "0.0 ± 0.0"),
    "inverted_pendulum": ("94.0 ± 202.1", "155.0 ± 22.9", "0.0 ± 0.0"),
}
PAPER_EXPERT_ACTIONS = {
    "ant": ("0.0 ± 7.1", "1.0 ± 0.9", "2.0 ± 1.4"),
    "halfcheetah": ("1.0 ± 5.6", "0.0 ± 0.9", "3.5 ± 4.5"),
    "inverted_double_pendulum": ("1.0 ± 3.8", "0.0 ± 0.0", "0.0 ± 0.0"),
    "inverted_pendulum": ("2.0 ± 4.1", "1.0 ± 1.1", "0.0 ± 0.0"),
}
PAPER_COLUMN = {"distance": 0, "ensemble": 1, "tube": 2}

LARGE_ENV_LOOP = {"iterations": 6, "eval_episodes": 3, "expert_episodes": 2, "train_steps": 300}


def bench_config(env: str, expert: Path, budget: str, *, tube_noise: float | None = None,
                 tube_statement: str = "joint", algorithms: tuple[str, ...] | None = None,
                 tube_quantile: str = "claim", tube_space: str | None = None) -> SweepConfig:
    """The sweep of one env at a budget (see module docstring); `tube_noise` σ of the expert's actions in the
    tube's rollouts (None: the loop's σ), `tube_statement` the tube's, `algorithms` a subset of the budget's
    (None: all of them), `tube_quantile` the radius's order statistic ("claim" or "max"), `tube_space` the tube
    variant over which the gate runs (None: the budget's)."""
    preset = PRESETS[env]
    if budget == "paper":
        return dataclasses.replace(preset, name=f"{env}-bench-paper", expert=str(expert))
    sigma = LoopParams().sigma if tube_noise is None else tube_noise
    large = env in ("halfcheetah", "ant")
    thresholds = ({"distance": ((0.1, 1.0),), "tube": ((0.5, 0.8),)} if large
                  else {"distance": PAPER_DISTANCE_GRID, "tube": PAPER_TUBE_GRID})
    loop = LARGE_ENV_LOOP if large else {"iterations": 10}
    chosen = ("tube", "distance", "ensemble", "lazy")
    if algorithms is not None:
        unknown = sorted(set(algorithms) - set(chosen))
        if unknown:
            raise SystemExit(f"--algorithms {' '.join(unknown)}: not in the cpu budget; allowed: {', '.join(chosen)}")
        chosen = tuple(a for a in chosen if a in algorithms)
    return SweepConfig(name=f"{env}-bench-cpu", env=env, expert=str(expert), seeds=(0, 1, 2, 3, 4),
                       algorithms=chosen, thresholds={k: v for k, v in thresholds.items() if k in chosen},
                       tube_variants=(tube_space,) if tube_space else ("obs",) if large else ("obs", "obs+action"),
                       # The tube of the noisy expert (the loop's sigma), as in the demo: a tube of the
                       # deterministic expert leaves TubeDAgger's novice almost no steps (README, demo).
                       tube=TubeSettings(action_noise=sigma, statement=tube_statement, quantile=tube_quantile),
                       loop=loop)


def _stat(values: np.ndarray, *, median: bool = False) -> str:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return "not solved"
    centre = np.median(values) if median else values.mean()
    spread = values.std(ddof=1) if values.size > 1 else 0.0  # pandas' std, as the paper's tables
    return f"{centre:.1f} ± {spread:.1f}"


def env_rows(env: str, run_dir: Path, seconds: float) -> list[str]:
    """Markdown rows: ours next to the paper's, per algorithm, at the best thresholds."""
    runs = best_thresholds(final_rows(ResultsStore(run_dir).read()))
    rows = []
    for (algorithm, variant), group in runs.groupby(["algorithm", "variant"], sort=False):
        solved = group["run/solved"].to_numpy() > 0
        switches = np.where(solved, group["run/switches_until_solved"], np.nan)
        actions = np.where(solved, group["run/expert_actions_until_solved"], np.nan)
        # The paper's "expert actions until solved" (0-3.5) reads as iterations until solved.
        iterations = np.where(solved, group["run/solved_iteration"], np.nan)
        first = group.iloc[0]
        pair = f"({first['beta_minus']:g}, {first['beta_plus']:g})" if first["thresholds_swept"] else "defaults"
        column = PAPER_COLUMN.get(algorithm)
        paper = ("–",) * 4 if column is None else (
            PAPER_REWARD[env][column], PAPER_SWITCHES_MAIN[env][column], PAPER_SWITCHES_APPENDIX[env][column],
            PAPER_EXPERT_ACTIONS[env][column])
        name = algorithm + (f" ({variant})" if variant else "")
        rows.append(f"| {env} | {name} | {pair} | {_stat(group['best_eval_reward'].to_numpy(), median=True)} "
                    f"| {paper[0]} | {int(solved.sum())}/{len(group)} | {_stat(switches)} | {paper[1]} / {paper[2]} "
                    f"| {_stat(iterations)} | {paper[3]} | {_stat(actions)} | {seconds:.0f} |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
    parser.add_argument("--budget", choices=("cpu", "paper"), default="cpu")
    parser.add_argument("--anchors", type=Path, default=DEFAULT_ANCHORS)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-paper")
    parser.add_argument("--tube-noise", type=float, default=None,
                        help="budget cpu: sigma of the expert's actions in the tube's rollouts (default: the loop's "
                             "sigma; 0: the deterministic expert's tube, the paper's)")
    parser.add_argument("--tube-statement", choices=("joint", "per-step"), default="joint",
                        help="budget cpu: the tube's statement")
    parser.add_argument("--algorithms", nargs="+", default=None, help="budget cpu: run only these")
    parser.add_argument("--tube-quantile", choices=("claim", "max"), default="claim",
                        help="budget cpu: the tube radius's order statistic (max: the tube before 2026-12-17)")
    parser.add_argument("--tube-space", choices=("obs", "obs+action", "state"), default=None,
                        help="budget cpu: the one tube variant to run (default: the budget's)")
    args = parser.parse_args()
    if args.budget == "paper" and (args.tube_noise is not None or args.algorithms is not None
                                   or args.tube_statement != "joint" or args.tube_quantile != "claim"
                                   or args.tube_space is not None):
        raise SystemExit("--tube-noise, --tube-statement and --algorithms apply to --budget cpu only (the paper "
                         "budget is its preset)")

    header = ("| env | algorithm | best (β−, β+) | best eval reward (median ± std) | paper | solved "
              "| switches until solved | paper (main / appendix) | iterations until solved "
              "| paper's 'expert actions until solved' | expert actions until solved [env steps, ours] "
              "| sweep wall [s] |")
    table = [header, "|---" * (header.count("|") - 1) + "|"]
    for env in args.envs:
        expert = args.anchors / f"{env}.ckpt"
        if not expert.is_file():
            print(f"# {env}: skipped, no anchor expert at {expert}", flush=True)
            continue
        config = bench_config(env, expert, args.budget, tube_noise=args.tube_noise, tube_statement=args.tube_statement,
                              algorithms=None if args.algorithms is None else tuple(args.algorithms),
                              tube_quantile=args.tube_quantile, tube_space=args.tube_space)
        print(f"# {env}: budget {args.budget}, algorithms {config.algorithms}, loop {config.loop}, "
              f"tube {config.tube}", flush=True)
        t0 = time.perf_counter()
        run_dir = args.out / (f"{env}-{args.budget}"
                              + ("" if args.tube_noise is None else f"-tube-noise-{args.tube_noise:g}")
                              + ("" if args.tube_statement == "joint" else f"-{args.tube_statement}")
                              + ("" if args.tube_quantile == "claim" else f"-{args.tube_quantile}")
                              + ("" if args.tube_space is None else f"-{args.tube_space.replace('+', '-')}")
                              + ("" if args.algorithms is None else "-" + "-".join(config.algorithms)))
        run_sweep(config, run_dir, progress=_print_progress(env), parents=True)
        seconds = time.perf_counter() - t0
        rows = env_rows(env, run_dir, seconds)
        print("\n".join([*table, *rows]), flush=True)
        table.extend(rows)
    print("\n" + "\n".join(table))


def _print_progress(env: str):
    """Plain-text progress (the bench's output goes to logs): one line per tube and per group."""
    started = time.perf_counter()

    def report(event: str, info: dict) -> None:
        if event in ("tube", "group"):
            print(f"#   {env} {time.perf_counter() - started:6.0f} s  {event}: "
                  f"{ {k: v for k, v in info.items() if k != 'cells'} }", flush=True)

    return report


if __name__ == "__main__":
    main()
