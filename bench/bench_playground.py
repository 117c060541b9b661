"""Benchmark: MuJoCo Playground's CartpoleBalance on a CPU through `envs.playground` (needs `.[playground]`).

Usage:  python bench/bench_playground.py [--envs 1024] [--ppo-steps 0] [--warp-dir DIR] [--rounds 3]

Prints, in one run:

* with `--warp-dir DIR` (a folder holding warp-lang, e.g. `pip install --no-deps --target DIR
  warp-lang==1.20.1`, the version Playground 0.2.0 pulls in): the seconds of `import brax.envs, mujoco.mjx`
  in fresh processes with DIR on PYTHONPATH and without it, alternated `--rounds` times (MJX imports Warp
  when it finds it), and the ratio of the medians;
* the adapter's vmapped step rate: `--envs` envs of `make_env("playground_CartpoleBalance")`, 100 steps in
  one jitted scan, after a compiling call;
* the return of a zero action, of a PD controller on the pole angle (gains 10, 1, 1, 1 on angle, angular
  velocity, cart position, cart velocity), over 8 episodes of 1000 steps through the
  same `make_env` (the env, its reward and the adapter's state handling, independent of any learning);
* with `--ppo-steps N > 0`: Playground's own training path, no tubedagger code (its
  `wrapper.wrap_for_brax_training` and Brax's `ppo.train` on its env), with Playground's published
  CartpoleBalance config but a CPU-sized batch (256 envs, batch 256, 8 minibatches, 4 updates per batch):
  the evaluation return at each of 6 evaluations and the seconds taken. BENCHMARKS-HISTORY.md "MuJoCo Playground on a
  CPU" records a run.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import subprocess
import sys
import time

import jax
import jax.numpy as jnp


def step_rate(env, n_envs: int) -> float:
    """Env steps per second of `n_envs` vmapped envs, 100 steps per jitted call (the second call timed)."""
    reset = jax.jit(jax.vmap(env.reset))
    state = reset(jax.random.split(jax.random.PRNGKey(0), n_envs))

    @jax.jit
    def hundred(state):
        def body(state, _):
            return jax.vmap(env.step)(state, jnp.zeros((n_envs, env.action_size))), None
        return jax.lax.scan(body, state, None, length=100)[0]

    state = jax.block_until_ready(hundred(state))
    start = time.perf_counter()
    jax.block_until_ready(hundred(state))
    return n_envs * 100 / (time.perf_counter() - start)


def controller_returns(env) -> dict[str, float]:
    """Mean return over 8 episodes of 1000 steps of a zero action and of a PD controller (obs = x, cos, sin,
    x', theta')."""
    def action(obs, gains):
        x, cos, sin, x_dot, theta_dot = obs
        return jnp.clip(jnp.array([gains[0] * jnp.arctan2(sin, cos) + gains[1] * theta_dot + gains[2] * x
                                   + gains[3] * x_dot]), -1.0, 1.0)

    @jax.jit
    def returns(gains):
        def episode(key):
            def body(carry, _):
                state, total = carry
                state = env.step(state, action(state.obs, gains))
                return (state, total + state.reward), None
            return jax.lax.scan(body, (env.reset(key), 0.0), None, length=1000)[0][1]
        return jax.vmap(episode)(jax.random.split(jax.random.PRNGKey(0), 8)).mean()

    return {"zero action": float(returns(jnp.zeros(4))), "PD (10, 1, 1, 1)": float(returns(jnp.array([10., 1., 1., 1.])))}


def playground_ppo(steps: int) -> None:
    """Playground's own training path with a CPU-sized batch; prints each evaluation."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo
    from mujoco_playground import registry, wrapper

    env = registry.load("CartpoleBalance", config_overrides={"impl": "jax"})
    start = time.perf_counter()

    def progress(done, metrics):
        print(f"  PPO (Playground's path) {time.perf_counter() - start:.0f} s: {done} steps, evaluation return "
              f"{float(metrics['eval/episode_reward']):.1f}", flush=True)

    ppo.train(environment=env, num_timesteps=steps, num_evals=6, reward_scaling=10.0, episode_length=1000,
              normalize_observations=True, action_repeat=1, unroll_length=30, num_minibatches=8,
              num_updates_per_batch=4, discounting=0.995, learning_rate=1e-3, entropy_cost=1e-2, num_envs=256,
              batch_size=256, seed=0, wrap_env_fn=wrapper.wrap_for_brax_training, progress_fn=progress,
              network_factory=functools.partial(ppo_networks.make_ppo_networks))
    print(f"  PPO (Playground's path): {steps} steps in {time.perf_counter() - start:.0f} s", flush=True)


def import_seconds(warp_dir: str | None) -> float:
    """Wall seconds of a fresh `python -c "import brax.envs, mujoco.mjx"`, with `warp_dir` on PYTHONPATH if given."""
    env = dict(os.environ)
    if warp_dir is not None:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (warp_dir, env.get("PYTHONPATH")) if p)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import brax.envs, mujoco.mjx"], env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def import_case(warp_dir: str, rounds: int) -> None:
    with_warp, without = [], []
    for _ in range(rounds):
        with_warp.append(import_seconds(warp_dir))
        without.append(import_seconds(None))
    ratio = statistics.median(with_warp) / statistics.median(without)
    print(f"  import brax.envs, mujoco.mjx: with warp-lang {', '.join(f'{t:.2f}' for t in with_warp)} s; without "
          f"{', '.join(f'{t:.2f}' for t in without)} s; median ratio {ratio:.2f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=1024)
    parser.add_argument("--ppo-steps", type=int, default=0)
    parser.add_argument("--warp-dir", default=None, help="a folder holding warp-lang: import times with and without")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if args.warp_dir is not None:
        import_case(args.warp_dir, args.rounds)
    from tubedagger.envs import make_env
    from tubedagger.envs.playground import register_known

    register_known()
    env = make_env("playground_CartpoleBalance")
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}")
    print(f"  step rate, {args.envs} envs: {step_rate(env, args.envs):,.0f} env steps/s", flush=True)
    for name, value in controller_returns(env).items():
        print(f"  return of a {name} over 8 episodes: {value:.1f}", flush=True)
    if args.ppo_steps > 0:
        playground_ppo(args.ppo_steps)


if __name__ == "__main__":
    main()
