"""The `tubedagger` command: one entry point, one subcommand per job.

Built with tyro from typed functions: every option and its help text comes
from the signature and the docstring of the function behind it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from tubedagger import progress as progress_ui


def envs() -> None:
    """List the environments with observation/action/state sizes, dt, episode length and solved reward."""
    import jax
    from rich.console import Console
    from rich.table import Table

    from tubedagger.envs import ENV_SPECS, env_dt, make_env, state_size
    from tubedagger.envs.registry import SOLVED_SOURCES

    table = Table(title="tubedagger environments (Brax backend: generalized)")
    for col in ("name", "obs", "act", "state", "dt [s]", "episode", "solved", "from"):
        table.add_column(col)
    for name, spec in ENV_SPECS.items():
        env = make_env(name, episode_length=None)
        # Shapes only: tracing reset is much faster than running it.
        obs = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1]
        table.add_row(
            name, str(obs), str(env.action_size), str(state_size(env)), f"{env_dt(env):.4g}",
            str(spec.episode_length), f"{spec.solved_reward:g}", spec.solved_source,
        )
    console = Console()
    console.print(table)
    console.print("state: length of the physical state (q, qd) that tubes start from; solved: eval return threshold")
    for key, text in SOLVED_SOURCES.items():
        console.print(f"  {key}: {text}")


EnvName = Annotated[str, tyro.conf.arg(metavar="ENV")]
OutDir = Annotated[Path, tyro.conf.arg(metavar="OUT")]


def train_expert(
    env: EnvName,
    out: OutDir,
    /,
    seed: int = 0,
    timesteps: Optional[int] = None,
    num_envs: Optional[int] = None,
    backend: Optional[str] = None,
    obs_mask: Optional[str] = None,
    eval_episodes: int = 16,
    overwrite: bool = False,
) -> None:
    """Train a PPO expert with the env's preset and save a checkpoint directory.

    Args:
        env: Environment name (see `tubedagger envs`).
        out: Checkpoint directory to write (refused if it exists, unless --overwrite).
        seed: PPO seed.
        timesteps: Override the preset's total environment steps.
        num_envs: Override the preset's number of parallel envs.
        backend: Brax backend (default: generalized, the paper's).
        obs_mask: Observation mask (q, qd, q+qd, first_half, second_half, odd, even, or indices "0,2").
        eval_episodes: Deterministic evaluation episodes for the recorded eval reward.
        overwrite: Replace an existing checkpoint directory.
    """
    from tubedagger.experts import preset_for
    from tubedagger.experts import train_expert as train

    preset = preset_for(env, num_timesteps=timesteps, num_envs=num_envs)
    with progress_ui.training_progress(f"PPO {env}", preset.num_timesteps) as report:
        path, expert = train(
            env, out, preset=preset, seed=seed, backend=backend, obs_mask=obs_mask,
            eval_episodes=eval_episodes, overwrite=overwrite, progress_fn=report,
        )
    r = expert.metadata["eval_reward"]
    print(
        f"saved {path}: eval reward {r['mean']:.2f} ± {r['std']:.2f} over {r['episodes']} episodes, "
        f"trained in {expert.metadata['train_seconds']:.0f} s"
    )


def eval_expert(
    path: Annotated[Path, tyro.conf.arg(metavar="CHECKPOINT")],
    /,
    env: Optional[str] = None,
    episodes: int = 10,
    seed: int = 0,
) -> None:
    """Print the mean ± std return of an expert's deterministic policy over N episodes.

    Args:
        path: Checkpoint directory, or a Brax pickle (then --env is required).
        env: Environment name; required for a pickle, checked against a checkpoint's own.
        episodes: Number of episodes.
        seed: Seed of the reset distribution.
    """
    import warnings

    from tubedagger.experts import evaluate_expert, expert_env, load_expert

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        expert = load_expert(path, env_name=env)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    start = time.monotonic()
    returns = evaluate_expert(expert, episodes=episodes, seed=seed, env=expert_env(expert))
    print(
        f"{expert.env_name}: return {returns.mean():.2f} ± {returns.std():.2f} over {episodes} episodes "
        f"(min {returns.min():.2f}, max {returns.max():.2f}; {time.monotonic() - start:.1f} s)"
    )


def import_expert(
    pickle_path: Annotated[Path, tyro.conf.arg(metavar="PICKLE")],
    out: OutDir,
    /,
    env: str,
    overwrite: bool = False,
) -> None:
    """Convert a `brax.io.model` PPO params pickle (trusted files only) into a safe checkpoint directory.

    Args:
        pickle_path: The pickle file (e.g. the paper authors' experts).
        out: Checkpoint directory to write.
        env: Environment the pickle was trained on.
        overwrite: Replace an existing checkpoint directory.
    """
    from tubedagger.experts import import_brax_pickle, save_expert
    from tubedagger.io_utils import refuse_existing

    refuse_existing(out, overwrite=overwrite)
    expert = import_brax_pickle(pickle_path, env)
    save_expert(expert, out, overwrite=overwrite)
    print(f"saved {out} ({expert.obs_size} obs, {expert.action_size} actions)")


def _print_summary(run_dir: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    from tubedagger.experiments.report import summary_table

    header, body = summary_table(run_dir)
    table = Table(title=f"{run_dir}: best thresholds per algorithm (median ± std over seeds)")
    for column in header:
        table.add_column(column)
    for row in body:
        table.add_row(*row)
    # Piped into a file or a log: no terminal width to respect, keep rows on one line.
    Console(width=None if sys.stdout.isatty() else 200).print(table)


def demo(out: Path = Path("runs/demo"), quick: bool = False, overwrite: bool = False) -> None:
    """Show what TubeDAgger is for: inverted_pendulum, TubeDAgger against LazyDAgger, the distance oracle,
    EnsembleDAgger, DAgger and BC over 5 seeds; ends with a summary and, in words, where TubeDAgger helped and
    where not.

    Writes a run folder with the results store, the tube, the report (Markdown, LaTeX) and figures.

    Args:
        out: Run folder to write (refused if it exists, unless --overwrite).
        quick: A smoke version for tests (2 seeds, 2 short iterations, 4 algorithms, small tube budget).
        overwrite: Replace an existing run folder, only once the new one is complete (only a tubedagger run
            folder is ever replaced).
    """
    from tubedagger.experiments.demo import run_demo

    from tubedagger.experiments.report import best_thresholds, final_rows
    from tubedagger.experiments.store import ResultsStore
    from tubedagger.experiments.verdict import verdict

    start = time.monotonic()
    report = run_demo(out, quick=quick, overwrite=overwrite)
    _print_summary(out)
    print("\nWhat this run shows:")
    for line in verdict(best_thresholds(final_rows(ResultsStore(out).read()))):
        print(line)
    if not quick:
        from tubedagger.experiments.demo import tube_diagnosis

        for line in tube_diagnosis(out):
            print(line)
    print(f"done in {time.monotonic() - start:.0f} s: report {report}, figures {report.parent / 'figures'}, "
          f"results {out / 'results'}, TensorBoard logs {out / 'tensorboard'}")


def sweep(
    config: Annotated[str, tyro.conf.arg(metavar="CONFIG")],
    out: OutDir,
    /,
    expert: Optional[Path] = None,
    executor: Literal["local", "ray"] = "local",
    address: Optional[str] = None,
) -> None:
    """Run a sweep (a .toml/.yaml file or a preset name: an env of the paper) into a run folder; resumes if interrupted.

    Args:
        config: Sweep config file (.toml, .yaml) or preset name (nav2d, inverted_pendulum, ant, ...).
        out: Run folder; rerunning with the same config skips the finished cells.
        expert: Expert checkpoint, overriding the config's (required for envs without a shipped expert).
        executor: local (this process) or ray (tasks on an existing Ray cluster, pip install -e ".[ray]").
        address: Ray cluster address for --executor ray (e.g. auto).
    """
    import dataclasses

    from tubedagger import progress as progress_ui
    from tubedagger.experiments import load_sweep_config, run_sweep, write_report

    sweep_config = load_sweep_config(config)
    if expert is not None:
        sweep_config = dataclasses.replace(sweep_config, expert=str(expert))
    with progress_ui.sweep_progress(f"sweep {sweep_config.name}") as progress:
        store = run_sweep(sweep_config, out, executor=executor, address=address, progress=progress)
    report = write_report(out)
    _print_summary(out)
    print(f"{len(store.cells())} cells in {out / 'results'}; report {report}")


def report(run_dir: Annotated[Path, tyro.conf.arg(metavar="RUN_DIR")], /) -> None:
    """Regenerate a run folder's report (tables in Markdown and LaTeX, figures) from its results store.

    Args:
        run_dir: A run folder written by `tubedagger demo` or `tubedagger sweep`.
    """
    from tubedagger.experiments import write_report

    path = write_report(run_dir)
    _print_summary(run_dir)
    print(f"wrote {path}, {path.parent / 'tables.tex'} and {path.parent / 'figures'}")


def tube() -> None:
    """Reach-tubes: `tubedagger tube compute|show|plot|certify|check` (see `tubedagger tube --help`)."""


COMMANDS = {
    "demo": demo,
    "sweep": sweep,
    "report": report,
    "envs": envs,
    "train-expert": train_expert,
    "eval-expert": eval_expert,
    "import-expert": import_expert,
    "tube": tube,
}


def main(argv: Optional[list[str]] = None) -> int:
    """Entry point: the one error path. Bad input exits 2, a failed operation (OSError) 1, Ctrl-C 130, each
    with a one-line message."""
    from tubedagger.compile_cache import enable_compilation_cache

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        enable_compilation_cache()  # see tubedagger.compile_cache: repeated runs skip XLA compiles
        if argv[:1] == ["tube"]:  # nested: tubedagger tube <command> ...
            from tubedagger.cli_tube import TUBE_COMMANDS

            result = tyro.extras.subcommand_cli_from_dict(TUBE_COMMANDS, prog="tubedagger tube", args=argv[1:])
        else:
            result = tyro.extras.subcommand_cli_from_dict(COMMANDS, prog="tubedagger", args=argv)
    except KeyboardInterrupt:
        print("tubedagger: interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileExistsError) as e:  # bad input (CheckpointError, StoreError, ... are ValueErrors)
        print(f"tubedagger: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a failed operation: permission denied, a full disk, a folder where a file belongs
        where = f"{e.filename}: " if e.filename else ""
        print(f"tubedagger: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1
    # Commands that decide something (tube certify, tube check) return their exit status.
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
