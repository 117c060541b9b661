"""`tubedagger demo`: the paper's comparison on nav2d, end to end, in minutes on a CPU.

Why nav2d: it is the paper's 2-D navigation toy example, its expert ships
with the package, its episodes are 200 steps of cheap JAX dynamics (Brax
envs compile for 15-65 s each on a CPU and inverted_pendulum's episodes are
1000 steps), and its top-down tube figure with the walls reads at a glance.

The demo builds the expert's tube (GoTube, the paper's gamma 0.2, mu 1.1,
r0 0.1, batch 512), then runs TubeDAgger, LazyDAgger, EnsembleDAgger, DAgger
and BC over 5 seeds (each algorithm one vmapped program), and writes a run
folder (results store, tubes, TensorBoard logs) with the Markdown report and
figures. TubeDAgger uses (beta_minus, beta_plus) = (0.2, 0.7), the
boundaries of the paper's nav2d figure; the baselines use their gates'
documented defaults.
"""

from __future__ import annotations

from pathlib import Path

from tubedagger.experiments.config import SweepConfig, TubeSettings


def demo_config(*, quick: bool = False) -> SweepConfig:
    """The demo's sweep; `quick` (for tests) shrinks seeds, iterations and the tube budget."""
    if quick:
        return SweepConfig(
            name="demo-quick", env="nav2d", seeds=(0, 1), algorithms=("tube", "lazy", "ensemble", "dagger", "bc"),
            thresholds={"tube": ((0.2, 0.7),)}, tube=TubeSettings(batch_size=64, bound="order"),
            loop={"iterations": 2, "eval_episodes": 2, "train_steps": 50, "expert_episodes": 2},
        )
    return SweepConfig(
        name="demo", env="nav2d", seeds=(0, 1, 2, 3, 4), algorithms=("tube", "lazy", "ensemble", "dagger", "bc"),
        thresholds={"tube": ((0.2, 0.7),)}, tube=TubeSettings(),
        loop={"iterations": 8, "eval_episodes": 8, "train_steps": 200, "expert_episodes": 4},
    )


def run_demo(out: str | Path, *, quick: bool = False, overwrite: bool = False) -> Path:
    """Run the demo into `out` (refused if it exists, unless overwrite); return the report's path."""
    import shutil

    from tubedagger import progress as progress_ui
    from tubedagger.experiments.report import write_report
    from tubedagger.experiments.sweep import run_sweep
    from tubedagger.io_utils import refuse_existing

    out = Path(out)
    refuse_existing(out, overwrite=overwrite)
    if out.exists():
        if not (out / "store.json").is_file():
            raise ValueError(f"{out} is not a tubedagger run folder; refusing to replace it")
        shutil.rmtree(out)
    config = demo_config(quick=quick)
    with progress_ui.sweep_progress(f"demo ({config.env}, {len(config.seeds)} seeds)") as progress:
        run_sweep(config, out, progress=progress)
    return write_report(out)
