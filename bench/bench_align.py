"""Benchmark: the paper's limitation (a time-shifted novice on the expert's path), per aligner.

Usage:  python bench/bench_align.py [--envs nav2d inverted_pendulum inverted_double_pendulum] [--episodes 32]
                                    [--seeds 5] [--no-scenario] [--no-loop] [--anchors DIR]

inverted_double_pendulum has no shipped expert: its expert is the paper
authors' (`--anchors`, default ../shared/anchor-experts/generalized/), and
it is measured in the scenario only (its loop runs are not in
`bench_loop.CONFIGS`).

Tube: the shipped expert's GoTube tube over observations with the sweeps'
defaults (reset starts, joint order-statistics bound, gamma 0.2, batch 512,
PCA metric) of the noisy expert (action noise sigma = 0.1, the loop's sigma),
horizon = the loop's episode length (`bench_loop.CONFIGS`).

Scenario (`--episodes` gated episodes per row, reset keys shared by all rows):
a fixed novice acts, the tube gate with (beta-, beta+) = (0.5, 0.8) decides
through `loop.step.decide` (the loop's own step logic) and the expert's
noisy action a* + 0.1 z is executed while it supervises. Novices:

  delayed k   zero action for the first k steps, then the expert's policy;
  slowed c    the expert's action times c;
  stopped     zero action throughout (nav2d: rests at its start, on the path
              but never arriving; inverted_pendulum: falls): a novice that
              must be taken over.

Reported per (env, novice, aligner): the novice alone's solved fraction (no
gate, same resets); the false take-over rate = the fraction of the episodes
that the novice alone solves in which the gate took over at least once;
take-overs (context switches) and expert actions per episode; the gated
episodes' mean reward.

Loop (`--seeds` seeds vmapped, one compile per aligner): TubeDAgger with
each aligner under `bench_loop.CONFIGS`, its learned novice: runs solved,
switches and expert actions until solved (mean over solved runs), final
evaluation reward (mean over runs).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bench_loop import CONFIGS
from tubedagger.envs import make_env
from tubedagger.envs.protocol import failure
from tubedagger.envs.registry import env_spec
from tubedagger.experiments.expert_tube import build_tube, resolve_expert
from tubedagger.loop import LoopParams, RunParams, TubeGate, make_run, until_solved_nan
from tubedagger.loop.gates import LoopSpec, StepContext
from tubedagger.loop.step import decide, episode_start, executed_action
from tubedagger.tube.align import FilterAligner, StepAligner, WindowAligner
from tubedagger.tube.gotube import GoTubeConfig

SIGMA = 0.1
ALIGNERS = {"step": StepAligner(), "window": WindowAligner(w=8),
            "window+slack+lag": WindowAligner(w=8, slack=0.05, max_lag=50), "filter": FilterAligner()}
NOVICES = {"nav2d": (("delayed", 10), ("delayed", 30), ("slowed", 0.7), ("stopped", 0)),
           "inverted_pendulum": (("delayed", 10), ("slowed", 0.7), ("slowed", 0.4), ("stopped", 0)),
           "inverted_double_pendulum": (("delayed", 10), ("slowed", 0.7), ("stopped", 0))}
ANCHORS = Path(__file__).resolve().parents[2] / "shared" / "anchor-experts" / "generalized"
EPISODE_LENGTH = {"inverted_double_pendulum": 1000}
"""Episode lengths of the envs outside `bench_loop.CONFIGS` (scenario only)."""


def noisy_tube(env_name: str, horizon: int, anchors: Path = ANCHORS):
    """The noisy expert's tube; an env without a shipped expert uses the anchor expert `anchors/<env>.ckpt`."""
    anchor = anchors / f"{env_name}.ckpt"
    resolved = resolve_expert(env_name, anchor if env_name in EPISODE_LENGTH else None)
    start = time.perf_counter()
    tube, report, _ = build_tube(resolved, GoTubeConfig(), with_action=False, horizon=horizon, action_noise=SIGMA)
    print(f"# {env_name} tube: {horizon} steps, {report.samples} samples, noisy expert sigma {SIGMA}, "
          f"{time.perf_counter() - start:.1f} s", flush=True)
    return resolved, tube


def novice_policy(kind: str, value, policy):
    """(obs, t) -> action of the fixed novice."""
    if kind == "delayed":
        return lambda obs, t: jnp.where(t < value, 0.0, 1.0) * policy(obs, jax.random.PRNGKey(0))
    if kind == "slowed":
        return lambda obs, t: value * policy(obs, jax.random.PRNGKey(0))
    return lambda obs, t: jnp.zeros_like(policy(obs, jax.random.PRNGKey(0)))


def scenario(env_name: str, episodes: int, anchors: Path = ANCHORS) -> list[str]:
    horizon = EPISODE_LENGTH[env_name] if env_name in EPISODE_LENGTH else CONFIGS[env_name].episode_length
    resolved, tube = noisy_tube(env_name, horizon, anchors)
    env = make_env(env_name, episode_length=horizon)
    expert = resolved.expert.policy(deterministic=True)
    spec = LoopSpec(obs_size=tube.dim, action_size=int(env.action_size))
    solved_reward = env_spec(env_name).solved_reward
    keys = jax.random.split(jax.random.PRNGKey(11), episodes)
    rows = []
    for kind, value in NOVICES[env_name]:
        novice = novice_policy(kind, value, expert)

        def alone(key):
            def step(carry, t):
                state, alive, total = carry
                nxt = env.step(state, jnp.clip(novice(state.obs, t), -1.0, 1.0))
                return (nxt, alive * (1 - nxt.done), total + alive * nxt.reward), None

            return jax.lax.scan(step, (env.reset(key), jnp.ones(()), jnp.zeros(())), jnp.arange(horizon))[0][2]

        solved_alone = np.asarray(jax.jit(jax.vmap(alone))(keys)) >= solved_reward
        for aligner_name, aligner in ALIGNERS.items():
            gate = TubeGate(tube=tube, aligner=aligner)
            params = RunParams(gate=gate.params(), loop=LoopParams(sigma=SIGMA)).as_arrays()

            def gated(key, gate=gate, params=params):
                noise = jax.random.normal(jax.random.fold_in(key, 1), (horizon, spec.action_size))

                def step(carry, inputs):
                    state, episode, alive = carry
                    t, z = inputs
                    proposed = jnp.clip(novice(state.obs, t), -1.0, 1.0)
                    ctx = StepContext(step=t, iteration=jnp.zeros((), jnp.int32), obs=state.obs,
                                      novice_action=proposed, member_actions=proposed[None],
                                      expert_action=expert(state.obs, key), key=key)
                    episode, decision = decide(gate, params, None, episode, ctx, spec=spec)
                    action, _ = executed_action(decision, proposed=proposed, expert_action=ctx.expert_action,
                                                unit_noise=z, sigma=params.loop.sigma, low=-1.0, high=1.0)
                    nxt = env.step(state, action)
                    out = (alive * nxt.reward, alive * decision.switched, alive * decision.expert_acts,
                           alive * failure(env, nxt))
                    return (nxt, episode, alive * (1 - nxt.done)), out

                carry = (env.reset(key), episode_start(gate), jnp.ones(()))
                reward, switched, acts, failed = jax.lax.scan(step, carry, (jnp.arange(horizon), noise))[1]
                return reward.sum(), switched.sum(), acts.sum(), failed.sum()

            reward, switches, acts, _ = map(np.asarray, jax.jit(jax.vmap(gated))(keys))
            took_over = switches > 0
            false_rate = took_over[solved_alone].mean() if solved_alone.any() else float("nan")
            novice_label = f"{kind} {value:g}" if kind != "stopped" else "stopped"
            row = (f"| {env_name} | {novice_label} | {solved_alone.mean():.2f} | {aligner_name} | "
                   f"{false_rate:.2f} | {took_over.mean():.2f} | {switches.mean():.2f} | {acts.mean():.1f} | "
                   f"{reward.mean():.1f} |")
            print(row, flush=True)
            rows.append(row)
    return rows


def loop_runs(env_name: str, seeds: int) -> list[str]:
    config = CONFIGS[env_name]
    resolved, tube = noisy_tube(env_name, config.episode_length)
    env = make_env(env_name)
    rows = []
    for aligner_name, aligner in ALIGNERS.items():
        gate = TubeGate(tube=tube, aligner=aligner)
        run = jax.jit(jax.vmap(make_run(env, resolved.expert, gate=gate, config=config), in_axes=(0, None)))
        start = time.perf_counter()
        m = jax.device_get(run(jax.random.split(jax.random.PRNGKey(0), seeds),
                               RunParams(gate=gate.params(), loop=LoopParams(sigma=SIGMA))))
        seconds = time.perf_counter() - start
        solved = np.asarray(m["run/solved"])

        def stat(x):
            x = x[~np.isnan(x)]
            return "–" if x.size == 0 else f"{x.mean():.1f} ± {x.std():.1f}"

        row = (f"| {env_name} | {aligner_name} | {int(solved.sum())}/{seeds} | "
               f"{stat(until_solved_nan(m, 'run/switches_until_solved'))} | "
               f"{stat(until_solved_nan(m, 'run/expert_actions_until_solved'))} | "
               f"{np.mean(m['run/final_eval_reward']):.1f} | {seconds:.0f} |")
        print(row, flush=True)
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["nav2d", "inverted_pendulum"], choices=sorted(NOVICES))
    parser.add_argument("--anchors", type=Path, default=ANCHORS)
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--no-scenario", action="store_true")
    parser.add_argument("--no-loop", action="store_true")
    args = parser.parse_args()
    print(f"# machine: {platform.processor() or platform.machine()}, {jax.device_count()} "
          f"{jax.devices()[0].platform} device(s); aligners: {ALIGNERS}")
    if not args.no_scenario:
        print("\n| env | novice | novice alone solves | aligner | false take-over rate | episodes taken over "
              "| take-overs / episode | expert actions / episode | gated reward |")
        print("|---|---|---|---|---|---|---|---|---|")
        for name in args.envs:
            if name in EPISODE_LENGTH and not (args.anchors / f"{name}.ckpt").is_file():
                print(f"# {name}: skipped, no anchor expert at {args.anchors / (name + '.ckpt')}")
                continue
            scenario(name, args.episodes, args.anchors)
    if not args.no_loop:
        print("\n| env | aligner | solved | switches until solved | expert actions until solved "
              "| final eval reward | wall [s] |")
        print("|---|---|---|---|---|---|---|")
        for name in args.envs:
            if name in CONFIGS:
                loop_runs(name, args.seeds)


if __name__ == "__main__":
    main()
