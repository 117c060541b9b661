"""Benchmark: the host driver's per-step cost against raw `env.step` + expert calls on InvertedPendulum-v5.

Usage:  python bench/bench_host.py [--steps 1000] [--vector 1 8 32] [--repeats 3]

Raw: a Python loop of `action = expert(obs); env.step(action)` over one
1000-step episode per env (for N > 1, a gymnasium SyncVectorEnv of N envs
stepped with one batched action, the expert called once per env). Driver:
`host.rollout.run_chunk`, one collection episode per env, with the distance
gate at β− = β+ = 0 and σ = 0 (the expert acts and is asked at every step:
the same expert calls and the same trajectories as raw, plus the loop's
jitted step, `loop.step.decide` + `executed_action` vmapped over the N envs,
once per env step). The expert is the LQR controller
(`host.experts.lqr_inverted_pendulum`, ~10 µs a call): the cheapest expert
there is, so the ratio is the worst case; a planner or a person makes the
driver's share vanish.

Printed per N: µs per env step (raw, driver), the ratio raw / driver (the
driver's speed as a fraction of raw stepping; the goal is >= 0.5), the
compiled step call alone (µs per call) and a trivial jitted function's call
(x + 1, the dispatch floor of this machine), and the step program's traces
(1: no recompilation over all repeats). Each figure is the best of
`--repeats` after a warm-up episode.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time

import gymnasium
import jax
import numpy as np

from tubedagger.host.driver import HostDriver
from tubedagger.host.experts import lqr_inverted_pendulum
from tubedagger.host.rollout import run_chunk
from tubedagger.loop import LoopConfig, RunParams, get_algorithm
from tubedagger.loop.buffer import buffer_init

ENV_ID = "InvertedPendulum-v5"


def make(n: int):
    if n == 1:
        return gymnasium.make(ENV_ID)
    return gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(ENV_ID)] * n)


def raw_steps(env, expert, n: int, steps: int) -> float:
    """Seconds per env step of `steps` steps of expert + env.step (N envs in lock-step)."""
    obs, _ = env.reset(seed=list(range(n)) if n > 1 else 0)
    start = time.perf_counter()
    for _ in range(steps):
        if n == 1:
            obs, _, terminated, truncated, _ = env.step(expert(obs))
            if terminated or truncated:
                obs, _ = env.reset()
        else:
            actions = np.stack([expert(o) for o in obs]).astype(np.float32)
            obs, *_ = env.step(actions)  # a vector env resets finished envs itself
    return (time.perf_counter() - start) / (steps * n)


def driver_steps(driver: HostDriver, n: int, state) -> tuple[float, int]:
    """(seconds per env step, live steps) of one collection episode per env through `run_chunk`."""
    novice_state, gate_state, params = state
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), n))
    start = time.perf_counter()
    out = run_chunk(driver.rollout, novice_state, gate_state, params, 0, keys, np.ones(n, bool), first_episode=0)
    seconds = time.perf_counter() - start
    live = int(out.alive.sum())
    return seconds / live, live


def call_times(driver: HostDriver, n: int, state, repeats: int = 300) -> tuple[float, float]:
    """(µs per call of the compiled step, µs per call of a trivial jitted x + 1), best of 3 blocks."""
    f = driver.functions
    novice_state, gate_state, params = state
    fixed = jax.device_put((novice_state.replace(opt_state=()), gate_state, params))  # as run_chunk passes them
    args = (*fixed, f.start(n), np.zeros((n, driver.spec.obs_size), np.float32),
            np.zeros((n, driver.spec.action_size), np.float32), np.full(n, np.nan, np.float32),
            np.zeros(n, np.int32), np.int32(0),
            np.asarray(jax.random.split(jax.random.PRNGKey(0), n)), np.zeros((n, driver.spec.action_size), np.float32),
            np.ones(n, bool))
    trivial = jax.jit(lambda x: x + 1)
    x = np.zeros((n, 4), np.float32)
    np.asarray(f.step(*args)[1]), np.asarray(trivial(x))

    def best(fn):
        times = []
        for _ in range(3):
            start = time.perf_counter()
            for _ in range(repeats):
                fn()
            times.append((time.perf_counter() - start) / repeats)
        return 1e6 * min(times)

    return best(lambda: np.asarray(f.step(*args)[1])), best(lambda: np.asarray(trivial(x)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--vector", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    entry = get_algorithm("distance")
    params = RunParams(gate=entry.params(beta_minus=0.0, beta_plus=0.0)).as_arrays()
    params = params.replace(loop=params.loop.replace(sigma=np.float32(0.0)))
    print(f"# {datetime.date.today()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"jax {jax.__version__}, gymnasium {gymnasium.__version__}")
    print("| envs N | raw [µs/env step] | driver [µs/env step] | ratio raw/driver | compiled step call [µs] | "
          "trivial jit call [µs] | step traces |")
    print("|---|---|---|---|---|---|---|")
    for n in args.vector:
        env = make(n)
        expert = lqr_inverted_pendulum(gymnasium.make(ENV_ID))
        config = LoopConfig(iterations=1, eval_episodes=1, expert_episodes=0, obs_normalizer="none",
                            episode_length=args.steps, stop_after_solved=None)
        driver = HostDriver(env, expert, gate=entry.make_gate(), config=config)
        novice_state = driver.core.novice.init(jax.random.PRNGKey(0))
        buffer = buffer_init(capacity=1, obs_size=driver.spec.obs_size, action_size=driver.spec.action_size)
        gate_state = driver.gate.init(jax.random.PRNGKey(1), spec=driver.spec, buffer=buffer,
                                      obs_mean=novice_state.obs_mean, obs_std=novice_state.obs_std)
        state = (novice_state, gate_state, params)
        driver_steps(driver, n, state)  # warm-up: compiles the step program once
        raw = min(raw_steps(env, expert, n, args.steps) for _ in range(args.repeats))
        timed = [driver_steps(driver, n, state) for _ in range(args.repeats)]
        host, live = min(t for t, _ in timed), timed[0][1]
        if live != args.steps * n:
            raise RuntimeError(f"the expert-driven episodes ended early ({live} of {args.steps * n} steps)")
        step_us, floor_us = call_times(driver, n, state)
        print(f"| {n} | {1e6 * raw:.1f} | {1e6 * host:.1f} | {raw / host:.2f} | {step_us:.1f} | {floor_us:.1f} | "
              f"{driver.functions.traces['step']} |", flush=True)
        if driver.functions.traces["step"] != 1:
            raise RuntimeError(f"the step program was traced {driver.functions.traces['step']} times")


if __name__ == "__main__":
    main()
