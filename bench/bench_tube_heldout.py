"""Benchmark: how much of a fresh, independent sample a tube holds, against what it claims.

Usage:  python bench/bench_tube_heldout.py [--env inverted_pendulum] [--horizon 1000] [--fresh 5000]

Builds the noisy expert's tube (σ 0.1 on the executed action, reset starts, γ 0.2, δ 1e-3, batch 512) with
each quantile rule and statement, then rolls out FRESH trajectories with keys no tube uses and the
executed-action noise from numpy's generator (an independent stream), and prints per tube: the joint inside
fraction (every slice at once), the worst and median per-step inside fraction, the joint inflation, and the
claim. A tube's claim is >= 0.8 for its statement; "max" tubes hold far more than they claim.
"""

from __future__ import annotations

import argparse
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.experiments.expert_tube import closed_loop_env, build_tube, resolve_expert
from tubedagger.tube.config import GoTubeConfig
from tubedagger.tube.tube import ratio

SIGMA = 0.1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="inverted_pendulum")
    parser.add_argument("--expert", default=None)
    parser.add_argument("--horizon", type=int, default=1000)
    parser.add_argument("--fresh", type=int, default=5000)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    resolved = resolve_expert(args.env, args.expert)
    env, policy = closed_loop_env(resolved), resolved.expert.policy(deterministic=True)
    noise = np.random.default_rng(2026).normal(size=(args.fresh, args.horizon, resolved.expert.action_size))
    keys = jax.random.split(jax.random.PRNGKey(987654), args.fresh)

    @jax.jit
    def observations(keys, noise):
        def one(key, z):
            def step(state, z_t):
                executed = jnp.clip(policy(state.obs, key) + SIGMA * z_t, -1.0, 1.0)
                stepped = env.step(state, executed)
                return jax.tree_util.tree_map(lambda old, new: jnp.where(state.done > 0, old, new), state,
                                              stepped), state.obs

            return jax.lax.scan(step, env.reset(key), z)[1]

        return jax.vmap(one)(keys, noise)

    obs = observations(keys, jnp.asarray(noise, jnp.float32))
    steps = jnp.arange(args.horizon)
    ratios = jax.jit(lambda tube: jax.vmap(lambda y: jax.vmap(lambda t, x: ratio(tube, t, x))(steps, y))(obs))
    print("| statement | quantile | mu | k of N | joint inside | per-step inside (worst, median) | joint inflation "
          "(median, max) |")
    print("|---|---|---|---|---|---|---|")
    for statement in ("joint", "per-step"):
        for quantile in ("claim", "max"):
            for mu in (1.0, 1.1):
                tube, report, _ = build_tube(resolved, GoTubeConfig(statement=statement, quantile=quantile, mu=mu),
                                             horizon=args.horizon, action_noise=SIGMA)
                r = np.asarray(ratios(tube))
                per_step = np.mean(r <= 1.0, axis=0)
                print(f"| {statement} | {quantile} | {mu:g} | {report.order_rank} of {report.samples} | "
                      f"{np.mean(r.max(axis=1) <= 1.0):.1%} | {per_step.min():.1%}, {np.median(per_step):.1%} | "
                      f"{report.joint_inflation[0]:.3g}, {report.joint_inflation[1]:.3g} |", flush=True)


if __name__ == "__main__":
    main()
