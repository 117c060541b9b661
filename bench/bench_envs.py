"""Benchmark: vmapped env throughput, and PPO wall time to the solved reward.

Usage:  python bench/bench_envs.py [--envs nav2d inverted_pendulum halfcheetah ant]
                                   [--batch-sizes 256 1024 4096] [--steps 100]
                                   [--heavy-steps 10] [--no-ppo]

Throughput: `steps` random-action steps of `batch` envs in one jitted
fori_loop; the loop carries the sum of all observations out of the jit, so
XLA cannot drop physics whose output is unused. Compilation is excluded
(one warm-up call); each figure is the best of 3 timed calls. Ratios between
envs and batch sizes come from the same run.

PPO: `train_expert` with the env's preset; time from the start of training
(compile included, as a user waits for it) to the first evaluation whose
reward reaches the env's solved threshold.
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp


CHEAP_ENVS = ("nav2d", "inverted_pendulum", "inverted_double_pendulum")


def throughput(name: str, batch: int, steps: int) -> tuple[float, float]:
    """(steps/s, compile seconds) for `batch` vmapped envs of `name`."""
    from tubedagger.envs import make_env

    env = make_env(name, episode_length=None)
    act = env.action_size

    @jax.jit
    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, batch))

        def body(i, carry):
            state, acc = carry
            a = jax.random.uniform(jax.random.fold_in(key, i), (batch, act), minval=-1, maxval=1)
            state = jax.vmap(env.step)(state, a)
            return state, acc + jnp.sum(state.obs)

        return jax.lax.fori_loop(0, steps, body, (state, jnp.zeros(())))[1]

    t0 = time.perf_counter()
    run(jax.random.PRNGKey(0)).block_until_ready()
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for i in range(3):
        t0 = time.perf_counter()
        run(jax.random.PRNGKey(i + 1)).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return batch * steps / best, compile_s


def ppo_time_to_solved(name: str) -> tuple[float | None, float, float]:
    """(seconds to the first solved eval or None, total seconds, final eval reward)."""
    import tempfile

    from tubedagger.envs import env_spec
    from tubedagger.experts import train_expert

    solved = env_spec(name).solved_reward
    start = time.monotonic()
    first: list[float] = []

    def progress(step, metrics):
        if not first and float(metrics.get("eval/episode_reward", float("-inf"))) >= solved:
            first.append(time.monotonic() - start)

    with tempfile.TemporaryDirectory() as tmp:
        _, expert = train_expert(name, f"{tmp}/expert", progress_fn=progress)
    return (first[0] if first else None), time.monotonic() - start, expert.metadata["eval_reward"]["mean"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["nav2d", "inverted_pendulum", "halfcheetah", "ant"])
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[256, 1024, 4096])
    parser.add_argument("--steps", type=int, default=100, help="steps per timed call (cheap envs)")
    parser.add_argument("--heavy-steps", type=int, default=10, help="steps per timed call for halfcheetah, ant and other 3-D bodies")
    parser.add_argument("--no-ppo", action="store_true")
    args = parser.parse_args()

    print(f"# machine: {platform.processor() or platform.machine()}, {jax.device_count()} {jax.devices()[0].platform} device(s)")
    print("| env | batch | steps/s | ratio to the first env, same batch | compile [s] |")
    print("|---|---|---|---|---|")
    base: dict[int, float] = {}
    for name in args.envs:
        for batch in args.batch_sizes:
            steps = args.steps if name in CHEAP_ENVS else args.heavy_steps
            sps, comp = throughput(name, batch, steps)
            base.setdefault(batch, sps)
            print(f"| {name} | {batch} | {sps:,.0f} | {sps / base[batch]:.4f} | {comp:.1f} |", flush=True)
    if args.no_ppo:
        return
    print("\n| env | PPO preset to solved [s] | whole training [s] | final eval reward |")
    print("|---|---|---|---|")
    for name in ("nav2d", "inverted_pendulum"):
        solved_s, total_s, reward = ppo_time_to_solved(name)
        shown = "not solved" if solved_s is None else f"{solved_s:.0f}"
        print(f"| {name} | {shown} | {total_s:.0f} | {reward:.1f} |", flush=True)


if __name__ == "__main__":
    main()
