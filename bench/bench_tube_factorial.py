"""Benchmark: which tube construction makes TubeDAgger's gate work, measured against the baselines.

Usage:  python bench/bench_tube_factorial.py [--env inverted_pendulum] [--expert CKPT] [--out DIR] [--gamma G] [--mu M]
                                            [--variants LABEL ...] [--no-baselines] [--seeds 0 1 2 3 4]

The factorial of tube constructions (issue "Tubes tight where the expert goes"):

| factor | levels |
|---|---|
| expert | det (deterministic), noisy (σ = the loop's 0.1 on the executed action) |
| statement | per-step, joint (calibrated scale) |
| space | obs, state (the env's physical state (q, qd)) |
| initial set | sphere (r0 0.1 around the nominal start, the paper's), reset (the env's reset distribution) |
| quantile | max, claim (the order statistic the claim needs) |

A variant's label is `expert-statement-space-initial-quantile` (say
`noisy-joint-obs-reset-claim`). The noisy expert needs reset starts (its
noise stream is split off the reset key; sphere starts carry no key), so
`noisy-*-sphere-*` is not built. On inverted_pendulum the observation is
the physical state (q, qd), so `state` equals `obs` there and only `obs`
is run by default. The paper's literal tube is `det-per-step-obs-sphere-max`.

`--budget large` (halfcheetah, ant) runs bench_paper's cpu budget there
instead (6 iterations, 3 evaluation episodes, the pair (0.5, 0.8)), so its
rows sit beside the baselines BENCHMARKS-HISTORY.md records at that budget.

Each variant is one sweep of TubeDAgger over the paper's (β−, β+) grid at
the demo's loop budget (8 iterations, 8 evaluation episodes, 300 training
steps, 2 demonstrations, σ 0.1, 5 seeds), plus the gate's operating point
(`experiments.gate_quality` at the best pair's β+: false alarms of the
noisy expert, missed failures of an untrained and a BC novice). The
baselines (LazyDAgger's classifier at its reference defaults, the distance
oracle over the paper's grid, EnsembleDAgger) run once at the same budget.

Printed: two Markdown tables, rows = variants and baselines, one at each
gate's best setting (the highest median best reward; ties, which every pair
reaches on inverted_pendulum, broken by the most solved runs, then the
fewest expert actions until solved: the same rule for the distance
oracle's grid), one with TubeDAgger
at the demo's pair (0.5, 0.8). Columns: (β−, β+), best evaluation reward (median ± std over seeds), solved runs,
switches until solved and expert actions until solved (mean ± std over
solved runs; env steps), the novice's share of collection steps (a gate
whose novice acts on < 5% is flagged "degenerate"), false-alarm and
missed-failure rates, the expert calls the tube cost, and wall time. Sweeps
resume: rerunning with the same --out reuses finished cells.
"""

from __future__ import annotations

import argparse
import itertools
import time
import warnings
from pathlib import Path

import numpy as np

from tubedagger.experiments import SweepConfig, TubeSettings, run_sweep
from tubedagger.experiments.config import PAPER_DISTANCE_GRID, PAPER_TUBE_GRID
from tubedagger.experiments.demo import DEMO_SIGMA
from tubedagger.experiments.report import final_rows
from tubedagger.experiments.store import ResultsStore

ROOT = Path(__file__).resolve().parents[1]
LOOP = {"iterations": 8, "eval_episodes": 8, "train_steps": 300, "expert_episodes": 2}
LARGE_LOOP = {"iterations": 6, "eval_episodes": 3, "expert_episodes": 2, "train_steps": 300}
"""`--budget large`: bench_paper's cpu budget for halfcheetah and ant (one pair per gate), so that its recorded
baselines (BENCHMARKS-HISTORY.md "The paper's tables") are at the same budget."""
LARGE_PAIRS = {"tube": ((0.5, 0.8),), "distance": ((0.1, 1.0),)}
LEVELS = {"expert": ("det", "noisy"), "statement": ("per-step", "joint"), "space": ("obs", "state"),
          "initial": ("sphere", "reset"), "quantile": ("max", "claim")}
LITERAL = "det-per-step-obs-sphere-max"
BASELINES = ("lazy", "distance", "ensemble")
DEGENERATE = 0.05
FIXED_PAIR = (0.5, 0.8)
"""The demo's (β−, β+), a row of the paper's tube grid."""


def all_variants(env: str) -> list[str]:
    """Every buildable label of the factorial (state only where it differs from obs)."""
    spaces = ("obs",) if env == "inverted_pendulum" else LEVELS["space"]
    labels = []
    for expert, statement, space, initial, quantile in itertools.product(
            LEVELS["expert"], LEVELS["statement"], spaces, LEVELS["initial"], LEVELS["quantile"]):
        if expert == "noisy" and initial == "sphere":
            continue
        labels.append("-".join((expert, statement, space, initial, quantile)))
    return labels


def parse(label: str) -> dict:
    """A label -> its levels; ValueError naming the bad part."""
    parts = label.replace("per-step", "per_step").split("-")
    if len(parts) != 5:
        raise ValueError(f"variant {label!r}: expected expert-statement-space-initial-quantile")
    levels = dict(zip(LEVELS, [p.replace("per_step", "per-step") for p in parts]))
    for factor, value in levels.items():
        if value not in LEVELS[factor]:
            raise ValueError(f"variant {label!r}: {factor} {value!r}; allowed: {', '.join(LEVELS[factor])}")
    if levels["expert"] == "noisy" and levels["initial"] == "sphere":
        raise ValueError(f"variant {label!r}: the noisy expert's tube needs reset starts")
    return levels


def _loop(budget: str, obs_normalizer: str) -> dict:
    return {**(LOOP if budget == "demo" else LARGE_LOOP), "obs_normalizer": obs_normalizer}


def variant_config(env: str, expert: str | None, label: str, seeds: tuple[int, ...],
                   budget: str = "demo", obs_normalizer: str = "expert", gamma: float | None = None,
                   mu: float | None = None) -> SweepConfig:
    levels = parse(label)
    tube = TubeSettings(action_noise=DEMO_SIGMA if levels["expert"] == "noisy" else 0.0,
                        statement=levels["statement"], initial_set=levels["initial"], quantile=levels["quantile"],
                        radius=0.1, **tube_overrides(gamma, mu))
    return SweepConfig(name=f"{env}-factorial-{label}{override_suffix(gamma, mu)}", env=env, expert=expert, seeds=seeds, algorithms=("tube",),
                       thresholds={"tube": PAPER_TUBE_GRID if budget == "demo" else LARGE_PAIRS["tube"]},
                       tube_variants=(levels["space"],), tube=tube, loop=_loop(budget, obs_normalizer),
                       loop_params={"sigma": DEMO_SIGMA})


def tube_overrides(gamma: float | None, mu: float | None) -> dict:
    """The TubeSettings fields `--gamma` / `--mu` replace (none: the tube's defaults, γ 0.2, and μ 1.0 under
    the claim radius or 1.1 under max)."""
    return {name: value for name, value in (("gamma", gamma), ("mu", mu)) if value is not None}


def override_suffix(gamma: float | None, mu: float | None) -> str:
    """The run folder's and the row's mark of a γ or μ other than the tube's default (none: the defaults)."""
    return "".join(f"-{name}{value:g}" for name, value in tube_overrides(gamma, mu).items())


def baseline_config(env: str, expert: str | None, seeds: tuple[int, ...], budget: str = "demo",
                    obs_normalizer: str = "expert") -> SweepConfig:
    # No gate of these reads a tube; the settings are spelled out so the folders of earlier runs resume.
    return SweepConfig(name=f"{env}-factorial-baselines", env=env, expert=expert, seeds=seeds, algorithms=BASELINES,
                       tube=TubeSettings(action_noise=0.0),
                       thresholds={"distance": PAPER_DISTANCE_GRID if budget == "demo" else LARGE_PAIRS["distance"]},
                       loop=_loop(budget, obs_normalizer), loop_params={"sigma": DEMO_SIGMA})


def _stat(values, *, median: bool = False) -> str:
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return "–"
    centre = np.median(values) if median else values.mean()
    spread = values.std(ddof=1) if values.size > 1 else 0.0
    return f"{centre:.1f} ± {spread:.1f}"


def chosen_runs(runs, pair: tuple[float, float] | None):
    """The runs of each algorithm at `pair` (where it was swept), or at its best setting: the highest median best
    reward, ties (inverted_pendulum: every pair reaches 1000) broken by the most solved runs, then the fewest
    mean expert actions until solved, then the fewest switches."""
    import pandas as pd

    chosen = []
    for _, group in runs.groupby("algorithm", sort=False):
        swept = bool(group["thresholds_swept"].iloc[0])
        if swept and pair is not None:
            at = group[np.isclose(group["beta_minus"], pair[0]) & np.isclose(group["beta_plus"], pair[1])]
            chosen.append(at if len(at) else group.iloc[:0])
            continue
        stats = []
        for setting, runs_at in group.groupby("setting", sort=False):
            solved = runs_at[runs_at["run/solved"] > 0]
            stats.append((-runs_at["best_eval_reward"].median(), -len(solved),
                          solved["run/expert_actions_until_solved"].mean() if len(solved) else np.inf,
                          solved["run/switches_until_solved"].mean() if len(solved) else np.inf, setting))
        best = min(stats, key=lambda row: tuple(np.nan_to_num(v, nan=np.inf) for v in row[:4]))[4]
        chosen.append(group[group["setting"] == best])
    return pd.concat(chosen)


def rows_of(run_dir: Path, name_of, quality: dict | None, seconds: float,
            pair: tuple[float, float] | None = None) -> list[str]:
    """Markdown rows of a run folder, one per algorithm at `pair` or at its best setting (`chosen_runs`)."""
    store_rows = ResultsStore(run_dir).read()
    runs = chosen_runs(final_rows(store_rows), pair)
    active = store_rows[store_rows["iteration/active"] > 0] if "iteration/active" in store_rows else store_rows
    totals = active.groupby("cell_id")[["collect/expert_actions", "collect/steps"]].sum()
    out = []
    for algorithm, group in runs.groupby("algorithm", sort=False):
        if group.empty:
            continue
        solved = group["run/solved"].to_numpy() > 0
        cells = group.index if group.index.name == "cell_id" else group["cell_id"]
        share = 1.0 - totals.loc[cells, "collect/expert_actions"].sum() / max(totals.loc[cells, "collect/steps"].sum(), 1)
        first = group.iloc[0]
        pair = f"({first['beta_minus']:g}, {first['beta_plus']:g})" if first["thresholds_swept"] else "defaults"
        flag = " (degenerate)" if share < DEGENERATE else ""
        q = quality or {}
        out.append(
            f"| {name_of(algorithm)} | {pair} | {_stat(group['best_eval_reward'], median=True)} | "
            f"{int(solved.sum())}/{len(group)} | {_stat(np.where(solved, group['run/switches_until_solved'], np.nan))} | "
            f"{_stat(np.where(solved, group['run/expert_actions_until_solved'], np.nan))} | {share:.1%}{flag} | "
            f"{_fmt(q.get('gate/false_alarm'))} | {_fmt(q.get('gate/missed_failure'))} | "
            f"{_count(q.get('tube/expert_calls'))} | {seconds:.0f} |")
    return out


def _fmt(value) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.1%}"


def _count(value) -> str:
    return "–" if value is None else f"{int(value):,}"


def quality_of(run_dir: Path, space: str, beta_plus: float, expert: str | None, env: str) -> dict:
    """`gate_quality` of the run's tube at beta_plus, cached in RUN_DIR/gate-quality-<beta_plus>.json."""
    import json

    cache = run_dir / f"gate-quality-{beta_plus:g}.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    quality = _measure_quality(run_dir, space, beta_plus, expert)
    cache.write_text(json.dumps(quality))
    return quality


def _measure_quality(run_dir: Path, space: str, beta_plus: float, expert: str | None) -> dict:
    from tubedagger.experiments.expert_tube import resolve_for_tube
    from tubedagger.experiments.gate_quality import GateQualitySettings, gate_quality
    from tubedagger.tube.io import load_tube

    tube, meta = load_tube(run_dir / "tubes" / f"{space.replace('+', '-')}.npz")
    resolved = resolve_for_tube(meta, expert)
    quality = gate_quality(tube, meta, resolved, GateQualitySettings(beta_plus=beta_plus, sigma=DEMO_SIGMA)).summary()
    quality["tube/expert_calls"] = meta.get("expert_calls")
    return quality


HEADER = ("| variant | best (β−, β+) | best eval reward (median ± std) | solved | switches until solved "
          "| expert actions until solved | novice share of collection steps | false alarms | missed failures "
          "| tube expert calls | wall [s] |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="inverted_pendulum")
    parser.add_argument("--expert", default=None, help="expert checkpoint (default: the env's shipped expert)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-factorial")
    parser.add_argument("--variants", nargs="+", default=None, help="labels (default: the whole factorial)")
    parser.add_argument("--no-baselines", action="store_true")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--budget", choices=("demo", "large"), default="demo",
                        help="demo: the demo's loop, the paper's tube grid; large: bench_paper's cpu budget for "
                             "halfcheetah and ant (6 iterations, one pair per gate)")
    parser.add_argument("--gamma", type=float, default=None,
                        help="the tubes' γ (the claim P >= 1 - γ; default: the tube's 0.2); rows and run folders "
                             "of another γ are marked -gamma<γ>")
    parser.add_argument("--mu", type=float, default=None,
                        help="the tubes' μ (radius = μ × the order statistic; default: the tube's, 1.0 under the claim "
                             "radius, the claim's own radius and the paper's appendix table, and 1.1 under max, the "
                             "paper's text); marked -mu<μ>")
    parser.add_argument("--obs-normalizer", choices=("expert", "demos", "none"), default="expert",
                        help="the novice's input scaling (default expert: the rows BENCHMARKS-HISTORY.md records were "
                             "measured with the expert's statistics, the loop's default until 2026-12-18)")
    args = parser.parse_args()
    variants = args.variants or all_variants(args.env)
    for label in variants:
        parse(label)  # every bad label before any work
    seeds = tuple(args.seeds)
    warnings.simplefilter("ignore")  # brax's maintenance notice and tube warnings go to the results
    table = [HEADER, "|---" * (HEADER.count("|") - 1) + "|"]
    fixed = [HEADER, "|---" * (HEADER.count("|") - 1) + "|"]
    if not args.no_baselines:
        started = time.perf_counter()
        run_dir = args.out / args.env / "baselines"
        run_sweep(baseline_config(args.env, args.expert, seeds, args.budget, args.obs_normalizer), run_dir,
                  parents=True)
        table += rows_of(run_dir, lambda a: f"baseline: {a}", None, time.perf_counter() - started)
        fixed += table[2:]
        print("\n".join(table), flush=True)
    for label in variants:
        started = time.perf_counter()
        run_dir = args.out / args.env / (label + override_suffix(args.gamma, args.mu))
        run_sweep(variant_config(args.env, args.expert, label, seeds, args.budget, args.obs_normalizer, args.gamma,
                                 args.mu), run_dir, parents=True)
        seconds = time.perf_counter() - started
        name = label + override_suffix(args.gamma, args.mu) + (" (the paper's literal tube)" if label == LITERAL else "")
        best = chosen_runs(final_rows(ResultsStore(run_dir).read()), None)
        best_plus = float(best.iloc[0]["beta_plus"])
        space = parse(label)["space"]
        table += rows_of(run_dir, lambda a: name, quality_of(run_dir, space, best_plus, args.expert, args.env),
                         seconds)
        fixed += rows_of(run_dir, lambda a: name, quality_of(run_dir, space, FIXED_PAIR[1], args.expert, args.env),
                         seconds, pair=FIXED_PAIR)
        print(table[-1], flush=True)
    print("\n## At each gate's best setting (ties: most solved, then fewest expert actions until solved)\n\n"
          + "\n".join(table), flush=True)
    print(f"\n## TubeDAgger at the demo's pair {FIXED_PAIR} (baselines at their best setting)\n\n"
          + "\n".join(fixed), flush=True)


if __name__ == "__main__":
    main()
