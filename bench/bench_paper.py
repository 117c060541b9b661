"""Benchmark: the paper's main tables, with the paper authors' own experts.

Usage:  python bench/bench_paper.py [--envs inverted_pendulum ...] [--budget cpu|paper]
                                    [--anchors DIR] [--out DIR]
                                    [--tube-noise SIGMA] [--tube-statement joint|per-step]
                                    [--tube-quantile claim|max] [--tube-space obs|obs+action|state]
                                    [--algorithms tube distance ...] [--obs-normalizer demos|expert|none] [--tube-mu MU]

For each env (inverted_pendulum, inverted_double_pendulum, halfcheetah, ant
by default; humanoid, humanoidstandup, pusher and reacher of the paper's
appendix on request) this runs a sweep (`tubedagger.experiments.run_sweep`) with the
expert from the anchor folder (`../shared/anchor-experts/generalized/<env>.ckpt`,
the Brax pickles the paper's first author trained; an env whose file is
absent is skipped with a message), then prints, next to the paper's figures:

* evaluation reward of the novice (median ± std over 5 seeds, at the best
  thresholds: tables "Comparison of evaluation rewards");
* context switches until solved as the paper counts them (the collections
  up to its solving index under collect → train → evaluate, a take-over at
  t = 0 not counted: `tubedagger.experiments.report`): the mean over the
  solved runs facing its main table ("the mean number"), the median facing
  its appendix table (whose "0.00 ± 7.08" is no mean of counts ≥ 0);
* its "expert actions until solved" (appendix, medians) faced by the median
  0-based index of the solving iteration under its order;
* ours: hand-overs before our solving iteration, expert actions in env steps;

and the wall time of each sweep. The paper's "LazyDAgger" column has two
readings, both run and both faced with it: the threshold sweep on the
distance to the expert's action (its appendix tables say "distance
expert"), the `distance` oracle; and LazyDAgger's classifier with (β_H,
β_R) = (β+, β−) on the action distance over the same grid,
`lazy-distance`. LazyDAgger with its reference thresholds (`lazy`) is an
extra row.

Budgets. `paper`: the env's preset (the paper's threshold grids, both tube
variants, 5 seeds; 10 iterations for inverted_pendulum, 20 otherwise).
`cpu` (the default; what a 2-core machine finishes in about an hour): 5
seeds; on inverted_pendulum and inverted_double_pendulum the full grids,
both tube variants and 10 iterations; on every other env the tube over
observations only and one threshold pair per algorithm (the paper's best: (0.1, 1) for the distance expert,
(0.5, 0.8) for the tube), fewer iterations and evaluation episodes there.
Tubes use the GoTube defaults (reset distribution, joint order bound) with
the loop's noise σ on the expert's executed actions (our choice; the
paper's tube of the deterministic expert is `--tube-noise 0`, which the cpu
budget's run folder then names: `<env>-cpu-tube-noise-0`; `--tube-statement
per-step` and `--algorithms` (a subset) are named in the folder too).
Columns follow the paper's quantities by the readings that fit its numbers
best (see the list above). `--obs-normalizer` sets the novice's input
scaling (default: the loop's, the demonstrations' statistics); the rows
BENCHMARKS-HISTORY.md recorded on 2026-12-14 used the expert's, the default then.
The sweeps are resumable: rerunning with the same --out reuses finished
cells (wall times then count only the new ones).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from tubedagger.experiments import PRESETS, SweepConfig, TubeSettings, paper_tables, run_sweep
from tubedagger.experiments.config import PAPER_DISTANCE_GRID, PAPER_TUBE_GRID
from tubedagger.experiments.report import best_thresholds, final_rows
from tubedagger.experiments.store import ResultsStore
from tubedagger.loop import LoopParams

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_ANCHORS = ROOT.parent / "shared" / "anchor-experts" / "generalized"
ENVS = ("inverted_pendulum", "inverted_double_pendulum", "halfcheetah", "ant")
"""The envs of the paper's main tables (the default)."""
APPENDIX_ENVS = ("humanoid", "humanoidstandup", "pusher", "reacher")
"""The further envs of its appendix tables; at the cpu budget they run as halfcheetah and ant do."""
SMALL = ("inverted_pendulum", "inverted_double_pendulum")

LARGE_ENV_LOOP = {"iterations": 6, "eval_episodes": 3, "expert_episodes": 2, "train_steps": 300}


def bench_config(env: str, expert: Path, budget: str, *, tube_noise: float | None = None,
                 tube_statement: str = "joint", algorithms: tuple[str, ...] | None = None,
                 tube_quantile: str = "claim", tube_space: str | None = None,
                 obs_normalizer: str | None = None, tube_mu: float | None = None) -> SweepConfig:
    """The sweep of one env at a budget (see module docstring); `tube_noise` σ of the expert's actions in the
    tube's rollouts (None: the loop's σ), `tube_statement` the tube's, `algorithms` a subset of the budget's
    (None: all of them), `tube_quantile` the radius's order statistic ("claim" or "max"), `tube_space` the tube
    variant over which the gate runs (None: the budget's), `obs_normalizer` the novice's input scaling (None: the
    loop's default), `tube_mu` the tube's tightness factor μ (None: GoTube's default, the paper's text's 1.1; its
    appendix table gives 1.0)."""
    preset = PRESETS[env]
    if budget == "paper":
        return dataclasses.replace(preset, name=f"{env}-bench-paper", expert=str(expert))
    sigma = LoopParams().sigma if tube_noise is None else tube_noise
    large = env not in SMALL
    distance_grid = ((0.1, 1.0),) if large else PAPER_DISTANCE_GRID
    thresholds = {"distance": distance_grid, "lazy-distance": distance_grid,
                  "tube": ((0.5, 0.8),) if large else PAPER_TUBE_GRID}
    inputs = preset.loop.obs_normalizer if obs_normalizer is None else obs_normalizer
    loop = {**(LARGE_ENV_LOOP if large else {"iterations": 10}), **({} if inputs is None else {"obs_normalizer": inputs})}
    chosen = ("tube", "distance", "lazy-distance", "ensemble", "lazy")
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
                       tube=TubeSettings(action_noise=sigma, statement=tube_statement, quantile=tube_quantile,
                                         **({} if tube_mu is None else {"mu": tube_mu})),
                       loop=loop)


def _stat(values: np.ndarray, *, median: bool = False) -> str:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return "not solved"
    centre = np.median(values) if median else values.mean()
    spread = values.std(ddof=1) if values.size > 1 else 0.0  # pandas' std, as the paper's tables
    return f"{centre:.1f} ± {spread:.1f}"


def env_rows(env: str, run_dir: Path, seconds: float) -> list[str]:
    """Markdown rows: ours next to the paper's, per algorithm, at the best thresholds.

    The columns facing the paper measure its quantities by the reading that fits its numbers best (see
    `tubedagger.experiments.report`): switches and the solving index under its collect → train → evaluate
    order, switches counted as flag differences; the main table's statistic is the mean, the appendix's the
    median. Ours (hand-overs before our solving iteration, expert actions in env steps) have their own columns.
    """
    runs = best_thresholds(final_rows(ResultsStore(run_dir).read()))
    rows = []
    for (algorithm, variant), group in runs.groupby(["algorithm", "variant"], sort=False):
        solved = group["run/solved"].to_numpy() > 0

        def until(column: str) -> np.ndarray:
            return np.where(solved, group[column], np.nan)

        paper_switches = until("run/paper_switches_until_solved_flag_diff")
        first = group.iloc[0]
        pair = f"({first['beta_minus']:g}, {first['beta_plus']:g})" if first["thresholds_swept"] else "defaults"
        paper = [paper_tables.text(table, env, algorithm) for table in (
            paper_tables.REWARD, paper_tables.SWITCHES_MAIN, paper_tables.SWITCHES_APPENDIX,
            paper_tables.EXPERT_ACTIONS_APPENDIX)]
        name = algorithm + (f" ({variant})" if variant else "")
        rows.append(f"| {env} | {name} | {pair} | {_stat(group['best_eval_reward'].to_numpy(), median=True)} "
                    f"| {paper[0]} | {int(solved.sum())}/{len(group)} "
                    f"| {_stat(paper_switches)} | {paper[1]} | {_stat(paper_switches, median=True)} | {paper[2]} "
                    f"| {_stat(until('run/paper_solved_index'), median=True)} | {paper[3]} "
                    f"| {_stat(until('run/switches_until_solved'))} "
                    f"| {_stat(until('run/expert_actions_until_solved'))} | {seconds:.0f} |")
    return rows


HEADER = ("| env | algorithm | best (β−, β+) | best eval reward (median ± std) | paper | solved "
          "| switches until solved, paper's count (mean ± std) | paper, main table "
          "| switches until solved, paper's count (median ± std) | paper, appendix "
          "| paper's solving index (median ± std) | paper's 'expert actions until solved' (appendix) "
          "| hand-overs until solved [ours, mean ± std] | expert actions until solved [env steps, ours, mean ± std] "
          "| sweep wall [s] |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS + APPENDIX_ENVS)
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
    parser.add_argument("--obs-normalizer", choices=("demos", "expert", "none"), default=None,
                        help="budget cpu: the novice's input scaling (default: the env's preset's: the raw "
                             "observations on inverted_pendulum, the expert's statistics elsewhere; the rows of "
                             "2026-12-14 were measured with expert everywhere)")
    parser.add_argument("--tube-mu", type=float, default=None,
                        help="budget cpu: the tube's tightness factor mu (default: GoTube's 1.1, the paper's text; "
                             "its appendix table gives 1.0)")
    parser.add_argument("--tube-space", choices=("obs", "obs+action", "state"), default=None,
                        help="budget cpu: the one tube variant to run (default: the budget's)")
    args = parser.parse_args()
    if args.budget == "paper" and (args.tube_noise is not None or args.algorithms is not None
                                   or args.tube_statement != "joint" or args.tube_quantile != "claim"
                                   or args.tube_space is not None or args.obs_normalizer is not None
                                   or args.tube_mu is not None):
        raise SystemExit("--tube-noise, --tube-statement and --algorithms apply to --budget cpu only (the paper "
                         "budget is its preset)")

    table = [HEADER, "|---" * (HEADER.count("|") - 1) + "|"]
    for env in args.envs:
        expert = args.anchors / f"{env}.ckpt"
        if not expert.is_file():
            print(f"# {env}: skipped, no anchor expert at {expert}", flush=True)
            continue
        config = bench_config(env, expert, args.budget, tube_noise=args.tube_noise, tube_statement=args.tube_statement,
                              algorithms=None if args.algorithms is None else tuple(args.algorithms),
                              tube_quantile=args.tube_quantile, tube_space=args.tube_space,
                              obs_normalizer=args.obs_normalizer, tube_mu=args.tube_mu)
        print(f"# {env}: budget {args.budget}, algorithms {config.algorithms}, loop {config.loop}, "
              f"tube {config.tube}", flush=True)
        t0 = time.perf_counter()
        run_dir = args.out / (f"{env}-{args.budget}"
                              + ("" if args.tube_noise is None else f"-tube-noise-{args.tube_noise:g}")
                              + ("" if args.tube_statement == "joint" else f"-{args.tube_statement}")
                              + ("" if args.tube_quantile == "claim" else f"-{args.tube_quantile}")
                              + ("" if args.tube_space is None else f"-{args.tube_space.replace('+', '-')}")
                              + ("" if args.obs_normalizer is None else f"-inputs-{args.obs_normalizer}")
                              + ("" if args.tube_mu is None else f"-mu-{args.tube_mu:g}")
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
