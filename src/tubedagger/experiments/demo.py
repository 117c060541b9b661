"""`tubedagger demo`: what TubeDAgger is for, measured, in minutes on a CPU.

Why inverted_pendulum: its expert ships with the package, it compiles in
about a second, and it is the task where the paper's claim can be checked
on two cores: every algorithm reaches the solved return (1000), so what
differs is the expert's effort until then. On nav2d every gate solves from
the demonstrations within 0-1 iterations, which shows nothing.

The demo builds the expert's reach-tube with the construction BENCHMARKS-HISTORY.md
measured best ("Which tube"): from the env's reset distribution, the joint
whole-trajectory order bound, γ 0.2, its radius the order statistic the
claim needs, of the expert whose executed actions carry the loop's noise
σ = the loop's default (the states the supervisor mode visits); then it runs
TubeDAgger (β−, β+) = (0.5, 0.8), a row of the paper's threshold table,
next to LazyDAgger (its doubt classifier at its reference thresholds), the
two readings of the paper's "LazyDAgger" column (the action-distance oracle,
`distance`, and LazyDAgger's classifier with (β_H, β_R) = (β+, β−) on the
action distance, `lazy-distance`), EnsembleDAgger (Menda et al.),
DAgger and BC, over 5 seeds, each algorithm one vmapped program. The run
stops once solved in 3 consecutive evaluations. It writes a run folder
(results store, tube, TensorBoard logs, report with figures, and each
single-novice gate's best novice under novices/, which `tubedagger play`
runs) and ends with
`experiments.verdict`: sentences with numbers that say where TubeDAgger helped and
where it did not, and whether that agrees with the paper.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tubedagger.experiments.config import SweepConfig, TubeSettings
from tubedagger.loop.config import DEFAULT_SIGMA

DEMO_ENV = "inverted_pendulum"
DEMO_ALGORITHMS = ("tube", "lazy", "lazy-distance", "distance", "ensemble", "dagger", "bc")
DEMO_PAIR = (0.5, 0.8)
DEMO_SIGMA = DEFAULT_SIGMA
"""σ of the noise on the expert's executed actions: the loop's, and the tube's rollouts' (so that the tube
bounds the states the noisy expert visits in supervisor mode)."""

DEMO_NOVICE = "best"
"""The demo keeps each single-novice gate's best novice (RUN_DIR/novices/<cell>/, `tubedagger play` runs it)."""


def demo_config(*, quick: bool = False, seeds: tuple[int, ...] | None = None, iterations: int | None = None,
                novice: str | None = DEMO_NOVICE) -> SweepConfig:
    """The demo's sweep; `quick` is a smoke test of the same pipeline for tests, on nav2d (whose programs
    compile several times faster than inverted_pendulum's), with 2 seeds, 2 iterations and a small tube.

    `seeds`, `iterations` replace the demo's 5 seeds (0-4) and 8 iterations; `novice` ("best", "final" or
    None) is the sweep's `novice` key.
    """
    if quick:
        config = SweepConfig(
            name="demo-quick", env="nav2d", seeds=(0, 1), algorithms=("tube", "lazy", "ensemble", "dagger", "bc"),
            thresholds={"tube": (DEMO_PAIR,)}, tube=TubeSettings(batch_size=64),
            loop={"iterations": 2, "eval_episodes": 2, "train_steps": 50, "expert_episodes": 2}, novice=novice,
        )
    else:
        config = SweepConfig(
            name="demo", env=DEMO_ENV, seeds=(0, 1, 2, 3, 4), algorithms=DEMO_ALGORITHMS,
            thresholds={"tube": (DEMO_PAIR,)}, tube=TubeSettings(),  # the chosen construction: the loop's sigma
            loop={"iterations": 8, "eval_episodes": 8, "train_steps": 300, "expert_episodes": 2},
            loop_params={"sigma": DEMO_SIGMA}, novice=novice,
        )
    changes = {}
    if seeds is not None:
        changes["seeds"] = tuple(seeds)
    if iterations is not None:
        changes["loop"] = dataclasses.replace(config.loop, iterations=iterations)
    return dataclasses.replace(config, **changes) if changes else config


def run_demo(out: str | Path, *, quick: bool = False, overwrite: bool = False, parents: bool = False,
             seeds: tuple[int, ...] | None = None, iterations: int | None = None,
             novice: str | None = DEMO_NOVICE) -> Path:
    """Run the demo into `out` (refused if it exists, unless overwrite); return the report's path.

    `seeds`, `iterations`, `novice` as `demo_config`'s (checked before anything is written).

    With overwrite, the new run is written beside the old one and swapped in
    only when it is complete: an interrupted demo leaves the old run intact.
    A missing parent folder of `out` is an error unless `parents` (the CLI
    sets it for its default `runs/demo` only, so a typo in --out builds no tree).
    """
    from tubedagger import progress as progress_ui
    from tubedagger.experiments.report import TUBE_DIAGNOSIS_FILE, write_report
    from tubedagger.experiments.sweep import run_sweep
    from tubedagger.io_utils import atomic_directory, refuse_existing

    out = Path(out)
    config = demo_config(quick=quick, seeds=seeds, iterations=iterations, novice=novice)
    refuse_existing(out, overwrite=overwrite)
    if not parents and not out.parent.is_dir():
        raise ValueError(f"the parent folder of {out} does not exist ({out.parent}); create it first")
    if out.exists() and not (out / "store.json").is_file():
        raise ValueError(f"{out} is not a tubedagger run folder; refusing to replace it")
    with atomic_directory(out, overwrite=overwrite, parents=parents) as tmp:
        run_dir = tmp / "run"  # run_sweep wants a new folder; moved into place below
        diagnosis: list[str] = []
        with progress_ui.sweep_progress(f"demo ({config.env}, {len(config.seeds)} seeds)") as progress:
            # The diagnosis needs only the tube: it runs on a core beside the algorithms' groups.
            run_sweep(config, run_dir, progress=progress,
                      beside=lambda folder: diagnosis.extend(tube_diagnosis(folder, config=config)))
        for item in run_dir.iterdir():
            item.rename(tmp / item.name)
        run_dir.rmdir()
        # The report and the command print it; written inside the staging folder, swapped in whole.
        (tmp / TUBE_DIAGNOSIS_FILE).write_text("\n".join(diagnosis) + "\n")
    return write_report(out)


def _missed(quality: dict) -> str:
    if not quality["gate/bad_novice_episodes"] > 0:
        return "no novice episode failed, so missed failures are not measured"
    return (f"it misses {100 * quality['gate/missed_failure']:.0f}% ({quality['gate/missed_failure_count']:.0f} of "
            f"{quality['gate/bad_novice_count']:.0f}) of the failing novice episodes")


def tube_diagnosis(out: str | Path, *, episodes: int = 32, config: SweepConfig | None = None) -> list[str]:
    """Sentences on how the demo's tube meets the states the loop visits (`tube_diagnosis.diagnose`).

    The demo's tube bounds the trajectories, from the reset distribution, of
    the expert whose executed actions carry the loop's noise σ (the states
    the supervisor mode visits; a tube built with `action_noise = 0` bounds
    the deterministic expert only). This measures: resets inside slice 0, and how often
    the noisy expert alone leaves the tube or never gets back below β−,
    at `config`'s (the demo's) TubeDAgger pair and σ; and the tube's
    operating point as a gate (`experiments.gate_quality`: false alarms of
    the noisy expert, missed failures of novices rolled out alone).
    """
    from tubedagger.experiments.expert_tube import resolve_for_tube
    from tubedagger.experiments.tube_diagnosis import DiagnoseSettings, diagnose
    from tubedagger.experiments.gate_quality import GateQualitySettings, gate_quality
    from tubedagger.loop import LoopParams, get_algorithm
    from tubedagger.tube.io import load_tube

    out = Path(out)
    config = config or demo_config()
    lines = []
    for path in sorted((out / "tubes").glob("*.npz")):
        tube, metadata = load_tube(path)
        params = get_algorithm("tube").params(**config.settings("tube")[0])
        sigma = LoopParams(**config.loop_params).sigma
        loop = config.loop
        settings = DiagnoseSettings(episodes=episodes, sigma=float(sigma), beta_plus=float(params.beta_plus),
                                    beta_minus=float(params.beta_minus))
        resolved = resolve_for_tube(metadata)
        diagnosis = diagnose(tube, metadata, resolved, settings)
        s = diagnosis.summary()
        # The gate's operating point (`tube diagnose --quality`), from the same noisy episodes.
        q = gate_quality(tube, metadata, resolved, GateQualitySettings(
            episodes=episodes, sigma=float(sigma), beta_plus=float(params.beta_plus), demos=loop.expert_episodes,
            train_steps=loop.train_steps, obs_normalizer=loop.obs_normalizer),
            noisy_ratios=diagnosis.episode_ratios).summary()
        lines.append(
            f"Tube {path.stem} ({metadata.get('statement')}, from the {metadata.get('initial_set')} set): "
            f"{100 * s['diagnose/reset_inside']:.0f}% of reset states inside slice 0; the noisy expert alone "
            f"(σ {settings.sigma:g}) is outside the tube on {100 * s['diagnose/noisy_steps_outside']:.0f}% of its "
            f"steps (median ratio {s['diagnose/noisy_ratio_median']:.3g}) and never gets back below β− "
            f"{settings.beta_minus:g} in {100 * s['diagnose/noisy_never_hand_back_episodes']:.0f}% of episodes. "
            + ("The tube was built with that noise on the expert's actions."
               if metadata.get("action_noise") else "The tube bounds the deterministic expert from the resets; it "
               "says nothing about the noise the loop adds to the expert's actions.")
            + f" As a gate at β+ {settings.beta_plus:g}: a false alarm in {100 * q['gate/false_alarm']:.0f}% "
            f"({q['gate/false_alarm_count']:.0f} of {q['gate/noisy_episodes']:.0f}) of the noisy expert's episodes; {_missed(q)} (novices alone: an untrained one and the BC novice of the "
            f"demonstrations). These checks asked the expert "
            f"{int(s['diagnose/expert_calls'] + q['gate/expert_calls']):,} times.")
    return lines
