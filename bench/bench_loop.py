"""Benchmark: interactive-loop throughput, and expert effort until solved per gate.

Usage:  python bench/bench_loop.py [--envs nav2d inverted_pendulum] [--seeds 5]
                                   [--grid 20] [--gates tube lazy ensemble distance]
                                   [--aligners step window filter]
                                   [--no-throughput] [--no-until-solved] [--no-aligner-cost]

Aligner cost: the tube gate with each aligner (defaults of `tube.align`),
timed in this one process against the step aligner: (a) the gate alone,
`TubeGate.score` with its per-step state over T steps of 9 episodes' stored
expert states (a jitted scan, vmapped over the episodes), and (b) the whole
compiled loop of the throughput runs (one run). Each figure is the best of 3
after a warm-up call; the ratio divides by the step aligner's time.

Throughput: a whole jitted run (expert demonstrations, then per iteration
novice training, doubt update, E evaluation + 1 collection episode of T
steps in one vmapped scan) for one run and for a vmapped grid of `--grid`
runs (seeds x thresholds), in env steps per second (every executed step of
every episode, as the raw loop counts them). The reference is raw stepping
in the same process: `env.step` + the expert's policy, vmapped over the
same number of parallel episodes (9 for one run, 9 x grid for the grid),
T steps in a jitted scan that returns the sum of the observations.
Compilation is excluded (one warm-up call); each figure is the best of 3.

Until solved: for each env, 5 seeds (vmapped, one compile per gate) of the
tube, lazy, ensemble and distance gates with each gate's documented default
parameters (`gate.params()`), the same LoopConfig for all
gates of an env. Reported: runs solved, and over the solved runs mean ± std
of context switches and expert actions until solved (summed over the
collections whose labels trained the first solving novice), plus the best
evaluation reward. The tube is the expert's GoTube tube over observations
at the paper's settings (gamma 0.2, mu 1.1, r0 0.1, one batch of 512, PCA
metric) from the env's reset distribution with the joint (whole-trajectory)
order-statistics bound; its construction time is printed and not part of
the throughput figures.
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.envs import make_env
from tubedagger.experts import load_shipped_expert
from tubedagger.loop import (
    DistanceGate,
    EnsembleGate,
    LazyGate,
    LoopConfig,
    RunParams,
    TubeGate,
    make_run,
    stack,
    until_solved_nan,
)
from tubedagger.experiments.expert_tube import build_tube, resolve_expert
from tubedagger.tube.gotube import GoTubeConfig

# Per env: the loop configuration of the until-solved comparison (and of the
# throughput runs, with fewer iterations). One nav2d demonstration and few
# Adam steps, so that behavioural cloning alone does not always solve it.
CONFIGS = {
    "nav2d": LoopConfig(iterations=6, episode_length=200, eval_episodes=8, expert_episodes=1, train_steps=100),
    "inverted_pendulum": LoopConfig(iterations=8, episode_length=1000, eval_episodes=8, expert_episodes=2,
                                    train_steps=300),
}


_TUBES: dict = {}


def expert_tube(env_name: str, expert, horizon: int):
    """The expert's GoTube tube over observations (see module docstring); prints its cost once."""
    if (env_name, horizon) in _TUBES:
        return _TUBES[env_name, horizon]
    config = GoTubeConfig(gamma=0.2, mu=1.1, batch_size=512, metric="pca")  # reset starts, joint order bound
    tube, report, _ = build_tube(resolve_expert(env_name), config, with_action=False, horizon=horizon, seed=7)
    print(f"# {env_name} tube: {horizon} steps, {report.samples} samples, {report.seconds:.1f} s, "
          f"coverage bound {float(np.min(report.coverage)):.3f}", flush=True)
    _TUBES[env_name, horizon] = tube
    return tube


def best_of(fn, *args, repeats: int = 3) -> tuple[float, float]:
    """(compile + first call seconds, best of `repeats` timed calls in seconds)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first, best


def raw_stepping(env, expert, batch: int, steps: int) -> tuple[float, float]:
    """(steps/s, compile seconds) of env.step + expert policy, `batch` envs vmapped."""
    policy = expert.policy()

    @jax.jit
    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, batch))

        def body(carry, k):
            state, acc = carry
            action = jax.vmap(policy)(state.obs, jax.random.split(k, batch))
            state = jax.vmap(env.step)(state, action)
            return (state, acc + jnp.sum(state.obs)), None

        return jax.lax.scan(body, (state, jnp.zeros(())), jax.random.split(key, steps))[0][1]

    first, best = best_of(run, jax.random.PRNGKey(0))
    return batch * steps / best, first


def throughput(name: str, grid: int) -> list[str]:
    env, expert = make_env(name), load_shipped_expert(name)
    config = CONFIGS[name]
    config = LoopConfig(**{**config.__dict__, "iterations": 3})
    horizon = config.episode_length
    tube = expert_tube(name, expert, horizon)
    gate = TubeGate(tube=tube)
    parallel = config.collect_episodes + config.eval_episodes
    steps_per_run = horizon * (config.expert_episodes + config.iterations * parallel)
    run = make_run(env, expert, gate=gate, config=config)
    rows = []
    single = jax.jit(run)
    comp, t = best_of(single, jax.random.PRNGKey(0), RunParams(gate=gate.params()))
    raw, raw_comp = raw_stepping(env, expert, parallel, horizon)
    rows.append(f"| {name} | 1 run | {parallel} | {steps_per_run / t:,.0f} | {raw:,.0f} | {steps_per_run / t / raw:.2f} "
                f"| {comp:.1f} |")
    # The grid: `grid` runs, thresholds (beta-, beta+) cycling through four of the paper's rows.
    pairs = [(0.5, 0.8), (0.8, 1.0), (0.7, 0.9), (0.9, 1.0)]
    hparams = stack([RunParams(gate=gate.params(beta_minus=pairs[i % 4][0], beta_plus=pairs[i % 4][1]))
                     for i in range(grid)])
    batched = jax.jit(jax.vmap(run))
    keys = jax.random.split(jax.random.PRNGKey(1), grid)
    comp, t = best_of(batched, keys, hparams)
    raw, raw_comp = raw_stepping(env, expert, parallel * grid, horizon)
    rows.append(f"| {name} | vmapped grid of {grid} | {parallel * grid} | {grid * steps_per_run / t:,.0f} | {raw:,.0f} "
                f"| {grid * steps_per_run / t / raw:.2f} | {comp:.1f} |")
    for row in rows:
        print(row, flush=True)
    return rows


def aligner_cost(name: str, aligners: list[str]) -> list[str]:
    """Rows (env, aligner, gate alone per step [us], ratio, whole loop [s], ratio), all against "step"."""
    from tubedagger.loop.gates import LoopSpec, StepContext
    from tubedagger.tube.align import make_aligner

    env, expert = make_env(name), load_shipped_expert(name)
    config = LoopConfig(**{**CONFIGS[name].__dict__, "iterations": 3})
    horizon = config.episode_length
    tube = expert_tube(name, expert, horizon)
    parallel = config.collect_episodes + config.eval_episodes
    policy = expert.policy()
    states = jax.jit(jax.vmap(lambda k: jax.lax.scan(
        lambda st, _: (env.step(st, policy(st.obs, k)), st.obs), env.reset(k), None, length=horizon)[1]))(
        jax.random.split(jax.random.PRNGKey(5), parallel))  # (parallel, T, obs)
    spec = LoopSpec(obs_size=tube.dim, action_size=int(env.action_size))
    timings = {}
    for aligner_name in ["step"] + [a for a in aligners if a != "step"]:
        gate = TubeGate(tube=tube, aligner=make_aligner(aligner_name))
        params = gate.params()

        def episode_scores(obs, gate=gate, params=params):
            def step(state, inputs):
                t, x = inputs
                ctx = StepContext(step=t, iteration=jnp.zeros((), jnp.int32), obs=x,
                                  novice_action=jnp.zeros(spec.action_size), member_actions=jnp.zeros((1, spec.action_size)),
                                  expert_action=jnp.zeros(spec.action_size), key=jax.random.PRNGKey(0))
                score, state = gate.score(params, None, state, ctx, spec=spec)
                return state, score.enter
            return jax.lax.scan(step, gate.init_step(), (jnp.arange(horizon, dtype=jnp.int32), obs))[1].sum()

        gate_alone = jax.jit(jax.vmap(episode_scores))
        _, t_gate = best_of(gate_alone, states)
        run = jax.jit(make_run(env, expert, gate=gate, config=config))
        _, t_loop = best_of(run, jax.random.PRNGKey(0), RunParams(gate=params))
        timings[aligner_name] = (t_gate / (parallel * horizon) * 1e6, t_loop)
    rows = []
    base_gate, base_loop = timings["step"]
    for aligner_name, (per_step, loop_s) in timings.items():
        row = (f"| {name} | {make_aligner(aligner_name)!r} | {per_step:.3f} | {per_step / base_gate:.2f} | "
               f"{loop_s:.3f} | {loop_s / base_loop:.2f} |")
        print(row, flush=True)
        rows.append(row)
    return rows


def until_solved(name: str, seeds: int, gates: list[str]) -> list[str]:
    env, expert = make_env(name), load_shipped_expert(name)
    config = CONFIGS[name]
    tube = expert_tube(name, expert, config.episode_length)
    make = {"tube": lambda: TubeGate(tube=tube), "lazy": LazyGate, "ensemble": EnsembleGate,
            "distance": DistanceGate}
    rows = []
    for gate_name in gates:
        gate = make[gate_name]()
        hparams = gate.params()
        run = jax.jit(jax.vmap(make_run(env, expert, gate=gate, config=config), in_axes=(0, None)))
        t0 = time.perf_counter()
        m = jax.device_get(run(jax.random.split(jax.random.PRNGKey(0), seeds), RunParams(gate=hparams)))
        seconds = time.perf_counter() - t0
        solved = np.asarray(m["run/solved"])
        switches = until_solved_nan(m, "run/switches_until_solved")
        actions = until_solved_nan(m, "run/expert_actions_until_solved")

        def stat(x):
            x = x[~np.isnan(x)]
            return "–" if x.size == 0 else f"{x.mean():.1f} ± {x.std():.1f}"

        thresholds = {"tube": f"({hparams.beta_minus}, {hparams.beta_plus})",
                      "lazy": f"P > {hparams.beta_plus}, τ_sup {hparams.tau_sup}, τ_auto {hparams.tau_auto}",
                      "ensemble": f"({hparams.beta_minus}, {hparams.beta_plus}), K = {gate.members if gate_name == 'ensemble' else 1}",
                      "distance": f"({hparams.beta_minus}, {hparams.beta_plus})"}[gate_name]
        per_seed = ", ".join("–" if not s else str(int(v)) for s, v in zip(solved, m["run/switches_until_solved"]))
        row = (f"| {name} | {gate_name} | {thresholds} | {int(solved.sum())}/{seeds} | {stat(switches)} | "
               f"{stat(actions)} | {per_seed} | {np.mean(m['run/best_eval_reward']):.1f} | "
               f"{np.mean(m['collect/failures'].sum(-1)):.1f} | {seconds:.0f} |")
        print(row, flush=True)
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["nav2d", "inverted_pendulum"], choices=sorted(CONFIGS))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--grid", type=int, default=20)
    parser.add_argument("--gates", nargs="+", default=["tube", "lazy", "ensemble", "distance"],
                        choices=["tube", "lazy", "ensemble", "distance"])
    parser.add_argument("--no-throughput", action="store_true")
    parser.add_argument("--no-until-solved", action="store_true")
    parser.add_argument("--aligners", nargs="+", default=["step", "window", "filter"],
                        choices=["step", "window", "filter"])
    parser.add_argument("--no-aligner-cost", action="store_true")
    args = parser.parse_args()

    print(f"# machine: {platform.processor() or platform.machine()}, {jax.device_count()} "
          f"{jax.devices()[0].platform} device(s)")
    for name in args.envs:
        print(f"# {name}: {CONFIGS[name]}")
    if not args.no_throughput:
        print("\n| env | runs | parallel episodes | loop env steps/s | raw env+expert steps/s | ratio | compile + first call [s] |")
        print("|---|---|---|---|---|---|---|")
        for name in args.envs:
            throughput(name, args.grid)
    if not args.no_aligner_cost:
        print("\n| env | aligner | gate alone per step [us] | ratio to step | whole loop run [s] | ratio to step |")
        print("|---|---|---|---|---|---|")
        for name in args.envs:
            aligner_cost(name, args.aligners)
    if not args.no_until_solved:
        print("\n| env | gate | thresholds | solved | switches until solved | expert actions until solved "
              "| switches per seed | best eval reward (mean) | collection failures per run | wall [s] |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name in args.envs:
            until_solved(name, args.seeds, args.gates)


if __name__ == "__main__":
    main()
