"""`tubedagger host-run | host-collect | host-tube`: TubeDAgger on Gymnasium envs with any expert.

The env is a Gymnasium id (`gymnasium.make`; 'module:Id' imports the module
that registers it) or a registered compiled env stepped from the host
(`host.compiled_env`), the expert a `module:callable` (see `tubedagger.host.callable_expert`)
or a Stable-Baselines3 model `sb3:PATH.zip` (`tubedagger.host.sb3_expert`).
Nothing heavy is imported at module level (`--help` never imports jax).
An expert that raises stops the command with exit status 1 and says what was
kept; rerunning the same command resumes.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from tubedagger.cli_common import defaulting
from tubedagger.host.teleop.config import BROWSER, TeleopConfig  # no jax either
from tubedagger.loop.config import DEFAULT_SIGMA, LoopConfig  # no jax: `--help` stays quick

EnvId = Annotated[str, tyro.conf.arg(metavar="ENV_ID")]
Expert = Annotated[str, tyro.conf.arg(metavar="MODULE:CALLABLE|sb3:PATH.zip")]
VecNormalizeArg = Annotated[Optional[Path], tyro.conf.arg(metavar="PATH.pkl")]
StateFnArg = Annotated[Optional[str], tyro.conf.arg(metavar="MODULE:CALLABLE")]
Int = Annotated[Optional[int], tyro.conf.arg(metavar="INT")]


def _expert_failed(error: Exception, kept: str) -> int:
    print(f"tubedagger: error: {error}", file=sys.stderr)
    print(f"tubedagger: {kept}; run the same command again to resume", file=sys.stderr)
    return 1


def host_run(
    env_id: EnvId,
    out: Annotated[Path, tyro.conf.arg(metavar="OUT")],
    /,
    expert: Expert,
    vecnormalize: VecNormalizeArg = None,
    algorithms: tuple[str, ...] = ("tube",),
    seeds: tuple[int, ...] = (0,),
    tube: Annotated[Optional[Path], tyro.conf.arg(metavar="TUBE")] = None,
    demos: Annotated[Optional[str], tyro.conf.arg(metavar="RECORDINGS.npz|minari:DATASET")] = None,
    loop: Annotated[LoopConfig, tyro.conf.arg(name="")] = LoopConfig(),
    sigma: float = DEFAULT_SIGMA,
    beta_minus: defaulting("FLOAT", "each gate's own") = None,
    beta_plus: defaulting("FLOAT", "each gate's own") = None,
    vector_envs: int = 1,
    state_fn: StateFnArg = None,
    name: str = "host",
    parents: bool = False,
    report: bool = True,
    novice: Optional[Literal["best", "final"]] = None,
    terminated_is_failure: bool = True,
    teleop: Annotated[TeleopConfig, tyro.conf.arg(name="")] = TeleopConfig(),
) -> int:
    """Run TubeDAgger and baselines on a Gymnasium env with a host-side expert into a run folder (resumable).

    The results store has the layout of a sweep's, so `tubedagger report OUT` works on it.

    Args:
        env_id: Gymnasium env id (e.g. InvertedPendulum-v5), or a registered compiled env stepped from the host
            (nav2d, inverted_pendulum, any name of `tubedagger envs`; e.g. with --expert
            tubedagger.host.experts:shipped_expert).
        out: Run folder (a new or empty folder, or one written by this command: finished cells are skipped).
        expert: The expert, 'module:callable' (obs -> action in env units), e.g.
            tubedagger.host.experts:lqr_inverted_pendulum, or a Stable-Baselines3 model sb3:PATH.zip (PPO, A2C,
            SAC, TD3, DDPG; its deterministic predict; pip install -e ".[sb3]"; an SB3 zip holds pickles:
            loading it runs code from the file, load only files you trust), or 'browser': you, at a local web
            page whose URL is printed (keys or a gamepad; docs/teleop.md; the --teleop-* options).
        vecnormalize: With sb3:PATH.zip: the VecNormalize statistics the model was trained with (VecNormalize.save),
            which normalise the expert's observations. A pickle: loading it runs code, load only files you trust.
        algorithms: Registered algorithms to run (tube, lazy, safe, ensemble, distance, dagger, bc, ...).
        seeds: Seeds, one run per algorithm and seed.
        tube: Tube file for tube algorithms (e.g. from `tubedagger host-tube`).
        demos: Recordings (a .npz, or minari:DATASET_ID) that seed the dataset instead of fresh expert episodes
            (no expert calls in the run; they were paid when recorded).
        loop: The loop's budget, network and optimiser (`tubedagger.loop.LoopConfig`, its defaults and checks:
            --iterations, --eval-episodes, --expert-episodes, --train-steps, --obs-normalizer, ...); here
            --episode-length and --solved-reward default to the env's TimeLimit and reward_threshold.
        sigma: Noise on executed expert actions, in the loop's [-1, 1] action units.
        beta_minus: beta- of algorithms with (beta-, beta+) thresholds.
        beta_plus: beta+ of algorithms with (beta-, beta+) thresholds.
        vector_envs: Run episodes this many at a time in a gymnasium SyncVectorEnv.
        state_fn: The env's physical state, 'module:callable' env -> (n,) (e.g.
            tubedagger.host.experts:mujoco_state): needed for a --tube over the state (host-tube --space state),
            called only for such a tube.
        name: The run's name in the report.
        parents: Create missing parent folders of OUT.
        report: Write OUT/report (tables and figures) at the end; --no-report prints the summary only (then
            `tubedagger report OUT` writes it).
        novice: Keep each single-novice gate's best or final novice in OUT/novices/<cell>/ (the expert
            checkpoint format; `tubedagger play OUT/novices/<cell>` runs it on the env).
        terminated_is_failure: An episode that ends by `terminated` is a failure (MuJoCo tasks end on a
            fall); --no-terminated-is-failure for envs that end on success (e.g. MountainCarContinuous).
        teleop: With --expert browser: the page's address and port, the control rate, when an absent page
            pauses the run, and a simulated person instead of you (`tubedagger.host.teleop.config.TeleopConfig`).
    """
    if expert == BROWSER:  # MuJoCo picks its OpenGL platform when first imported: offscreen, for the page's frames
        from tubedagger.host.teleop.frames import use_offscreen_gl

        use_offscreen_gl()
    from tubedagger.experiments.report import write_report
    from tubedagger.host.callable_expert import ExpertError
    from tubedagger.host.experiment import HostRunSpec, run_host_experiment
    from tubedagger.loop import get_algorithm

    thresholds = {k: v for k, v in (("beta_minus", beta_minus), ("beta_plus", beta_plus)) if v is not None}
    params = {a: thresholds for a in algorithms if thresholds and get_algorithm(a).thresholds}
    if thresholds and not params:
        from tubedagger.loop import ALGORITHMS

        takers = [name for name, entry in ALGORITHMS.items() if entry.thresholds]
        raise ValueError(f"--beta-minus/--beta-plus given, but none of --algorithms {' '.join(algorithms)} has "
                         f"(beta-, beta+) thresholds; allowed with: {', '.join(takers)}")
    spec = HostRunSpec(env_id=env_id, expert=expert, algorithms=tuple(algorithms), seeds=tuple(seeds),
                       tube=str(tube) if tube else None, demos=str(demos) if demos else None, loop=loop, sigma=sigma,
                       params=params, vector_envs=vector_envs, name=name,
                       state_fn=state_fn, novice=novice, terminated_is_failure=terminated_is_failure,
                       vecnormalize=str(vecnormalize) if vecnormalize else None)

    def progress(event: str, info: dict) -> None:
        if event == "cell":
            print(f"{info['label']}: running", flush=True)
        elif event == "iteration":
            m = info["metrics"]
            print(f"  {info['label']} iteration {info['iteration']}: eval reward {m['eval/reward']:.1f}, expert "
                  f"acted {int(m['collect/expert_actions'])} steps, asked {int(m['collect/expert_queries'])}, "
                  f"{int(m['collect/switches'])} switches", flush=True)

    try:
        if expert == BROWSER:
            from tubedagger.host.teleop.run import run_teleop

            store = run_teleop(spec, out, teleop, parents=parents, progress_fn=progress,
                               announce=lambda line: print(line, flush=True))
        else:
            store = run_host_experiment(spec, out, parents=parents, progress_fn=progress)
    except ExpertError as error:
        return _expert_failed(error, f"finished runs are in {out / 'results'}, the running one's collected "
                                     f"episodes in {out / 'host'}")
    from tubedagger.cli_common import print_summary, print_table

    written = write_report(out) if report else None
    print_summary(out, f"{out}: per algorithm")
    print_table(*_asked_and_acted(out), title="expert calls: demonstrations, the tube, and the loop until solved "
                                                "(asked vs acted, env steps, mean over solved runs; expert s: the "
                                                "expert's wall-clock seconds, the whole run)")
    runs = len(store.cells())
    print(f"{runs} run{'s' if runs != 1 else ''} in {out / 'results'}" + (f"; report {written}" if written else ""))
    return 0


def _asked_and_acted(run_dir: Path) -> tuple[list[str], list[list[str]]]:
    """(header, rows): per algorithm at its best setting (the summary's order), what the expert was asked.

    The demonstrations' and the tube's calls (`experiments.expert_calls`), the loop's queries and actions until
    solved (mean over the solved runs), and the total until solved.
    """
    from tubedagger.experiments.expert_calls import with_totals
    from tubedagger.experiments.report import _entry_order, best_thresholds, final_rows
    from tubedagger.experiments.store import ResultsStore

    runs = with_totals(best_thresholds(final_rows(ResultsStore(run_dir).read())))
    seconds = "run/expert_seconds" in runs
    body = []
    for entry in _entry_order(runs):
        group = runs[runs["entry"] == entry]
        solved = group[group["run/solved"] > 0]
        paid = [f"{group['calls/demos'].mean():.0f}", f"{group['calls/tube'].max():.0f}"]
        spent = [f"{group['run/expert_seconds'].mean():.1f}"] if seconds else []
        if solved.empty:
            body.append([entry, *paid, "not solved", "not solved", "not solved", *spent, f"0/{len(group)}"])
            continue
        body.append([entry, *paid, f"{solved['run/expert_queries_until_solved'].mean():.1f}",
                     f"{solved['run/expert_actions_until_solved'].mean():.1f}",
                     f"{solved['calls/total_until_solved'].mean():.1f}", *spent, f"{len(solved)}/{len(group)}"])
    return ["algorithm", "demos", "tube", "asked", "acted", "total asked", *(["expert s"] if seconds else []),
            "solved"], body


def host_collect(
    env_id: EnvId,
    out: Annotated[Path, tyro.conf.arg(metavar="RECORDINGS.npz")],
    /,
    expert: Expert,
    vecnormalize: VecNormalizeArg = None,
    episodes: int = 600,
    seed: int = 0,
    horizon: defaulting("INT", "the env's TimeLimit", int) = None,
    action_noise: float = 0.0,
    state_fn: StateFnArg = None,
    overwrite: bool = False,
) -> int:
    """Record expert episodes from a Gymnasium env into a recordings file (obs, alive, actions, rewards, and
    with --state-fn the physical states).

    Args:
        env_id: Gymnasium env id, or a registered compiled env stepped from the host (nav2d, ...).
        out: Recordings file to write (.npz; refused if it exists, unless --overwrite).
        expert: The expert, 'module:callable', or a Stable-Baselines3 model sb3:PATH.zip (loading its pickles
            runs code from the file: load only files you trust).
        vecnormalize: With sb3:PATH.zip: the VecNormalize statistics the model was trained with (a pickle, trusted
            files only).
        episodes: Episodes to record (a joint tube at gamma 0.2, delta 1e-3 needs 31 counted ones beyond the
            probe's 32).
        seed: Seed of the reset seeds.
        horizon: Steps per episode.
        action_noise: Execute clip(a* + sigma z) in [-1, 1] action units (the loop's noisy expert; the recorded
            action is a*), so that a tube from the file holds the noisy expert's states.
        state_fn: Also record the env's physical state at every step, 'module:callable' env -> (n,) (e.g.
            tubedagger.host.experts:mujoco_state: qpos, qvel), for `host-tube --space state`.
        overwrite: Replace an existing file.
    """
    from tubedagger.host.collect import collect_recordings
    from tubedagger.host.callable_expert import ExpertError, load_expert_callable
    from tubedagger.host.spaces import make_gym_env
    from tubedagger.io_utils import check_output
    from tubedagger.tube.recorded import save_recordings

    from tubedagger.host.state import load_state_fn

    check_output(out, kind="file", overwrite=overwrite, what="OUT")
    env = make_gym_env(env_id)
    fn = load_expert_callable(expert, env, vecnormalize=vecnormalize)
    if state_fn is not None:
        load_state_fn(state_fn)  # a module that does not import stops here, before any episode
    try:
        rec = collect_recordings(env, fn, episodes=episodes, seed=seed, horizon=horizon,
                                 action_noise=action_noise, state_fn=state_fn)
    except ExpertError as error:
        return _expert_failed(error, "nothing was written")
    save_recordings(rec, out, overwrite=overwrite)
    returns = rec.returns()
    states = f", states of size {rec.state.shape[-1]}" if rec.state is not None else ""
    print(f"wrote {out}: {rec.episodes} episodes of up to {rec.horizon} steps{states}, return {returns.mean():.2f} "
          f"± {returns.std():.2f} (min {returns.min():.2f}, max {returns.max():.2f})")
    return 0


def host_tube(
    recordings: Annotated[str, tyro.conf.arg(metavar="RECORDINGS.npz|minari:DATASET")],
    out: Annotated[Path, tyro.conf.arg(metavar="TUBE.npz")],
    /,
    gamma: float = 0.2,
    mu: Annotated[Optional[float], tyro.conf.arg(metavar="FLOAT")] = None,
    delta: float = 1e-3,
    statement: Literal["joint", "per-step"] = "joint",
    quantile: Literal["claim", "max"] = "claim",
    metric: Literal["pca", "ball"] = "pca",
    probe: int = 32,
    with_action: bool = False,
    space: Literal["obs", "state"] = "obs",
    overwrite: bool = False,
    allow_unconverged: bool = False,
) -> int:
    """Build a reach-tube from recorded trajectories (distribution-free order bound) in the tube file format.

    The tube's statement is about trajectories from the recorded start distribution. `tubedagger tube show|plot|
    check` read the file. Exit 1 (nothing saved) when there are too few episodes for confidence 1 - delta,
    unless --allow-unconverged.

    Args:
        recordings: A recordings .npz (see tubedagger.tube.recorded) or minari:DATASET_ID (a local Minari dataset,
            pip install -e ".[minari]").
        out: Tube file to write (refused if it exists, unless --overwrite).
        gamma: Allowed probability of a fresh trajectory outside the tube (joint) or a slice (per-step).
        mu: Radius factor over the counted order statistic (>= 1; default 1.0 under --quantile claim: the
            radius the claim needs, not more; 1.1 under max).
        delta: Target: the claim's confidence >= 1 - delta over the N counted episodes.
        statement: joint (every slice at once) or per-step.
        quantile: claim (the k-th smallest counted score the claim needs, k the smallest with
            P(Binomial(N, 1 - gamma) >= k) <= delta) or max (the largest).
        metric: pca (ellipsoids from the probe episodes) or ball.
        probe: Episodes (the file's first) that fix the centre and metric; the rest are counted.
        with_action: A tube of observation + action (actions scaled to [-1, 1]).
        space: What the tube is over: obs (the observations) or state (the recorded physical states, from
            host-collect --state-fn; host-run then needs the same --state-fn). Recordings without states give an
            obs tube, with a warning.
        overwrite: Replace an existing tube file.
        allow_unconverged: Save a tube below the target confidence (its metadata says so).
    """
    import dataclasses
    import warnings

    from tubedagger.io_utils import check_output
    from tubedagger.tube.gotube import CoverageWarning
    from tubedagger.tube.io import save_tube
    from tubedagger.tube.recorded import RecordedTubeConfig, read_recordings, recorded_tube

    config = RecordedTubeConfig(gamma=gamma, mu=mu, delta=delta, statement=statement, quantile=quantile,
                                metric=metric, probe=probe, with_action=with_action, space=space)
    if out.is_dir():
        raise ValueError(f"OUT {out} is a folder; give a file path ending in .npz")
    check_output(out, kind="file", overwrite=overwrite, what="OUT")
    rec = read_recordings(recordings)
    if space == "state" and rec.state is None:  # the choice: an obs tube, said, rather than nothing
        print(f"tubedagger: warning: {recordings} holds no states, so the tube is over the observations; to record "
              "states, run host-collect with --state-fn MODULE:CALLABLE (e.g. tubedagger.host.experts:mujoco_state)",
              file=sys.stderr)
        config = dataclasses.replace(config, space="obs")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CoverageWarning)  # said below, in words
        tube, meta = recorded_tube(rec, config)
    if not meta["converged"] and not allow_unconverged:
        print(f"tubedagger: not saved: {meta['samples']} counted episodes reach confidence "
              f"{meta['order_confidence']:.4f} < 1 - delta = {1 - delta:g}; record at least "
              f"{config.order_samples + probe} episodes, or pass --allow-unconverged", file=sys.stderr)
        return 1
    save_tube(tube, out, meta, overwrite=overwrite)
    print(f"wrote {out}: {tube.horizon} steps, dim {tube.dim}, over {meta['coordinates']}; claim: {meta['claim']}")
    return 0


HOST_COMMANDS = {"host-run": host_run, "host-collect": host_collect, "host-tube": host_tube}
