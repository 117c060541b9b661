"""Metrics of the interactive loop: per iteration, and totals per run.

Per iteration i (arrays with a leading (iterations,) axis in the run's output):

| name | meaning |
|---|---|
| eval/reward | mean return of the novice θ_i alone over E episodes |
| eval/failures | evaluation episodes that ended early by failure |
| eval/solved | eval/reward ≥ the solved reward |
| collect/reward | mean return of the combined agent (gate + θ_i + expert) |
| collect/switches | novice → expert hand-overs, summed over the collection episodes (a take-over at t = 0 counts) |
| collect/switches_flag_diff | the same, counted as the authors' post-processing does: the steps t ≥ 1 at which the per-step "novice acting" flag falls from 1 to 0 (a take-over at t = 0 has no earlier step and never shows) |
| collect/expert_actions | steps the expert acted (its noisy action executed) |
| collect/labels | (state, expert action) pairs added to the dataset |
| collect/expert_queries | steps at which the expert had to be asked: every alive step for oracle gates and for DAgger's label-all, else the steps it acted |
| collect/novice_fraction | steps the novice acted / steps alive |
| collect/failures | collection episodes that ended early by failure (a crash, a fall) |
| collect/steps | steps alive, summed over the collection episodes |
| collect/score_mean, collect/score_max | the gate's enter score over the finite values of alive steps |
| collect/nonfinite_obs, collect/nonfinite_scores, collect/nonfinite_actions | alive collection steps with a NaN/inf observation, a NaN doubt score (the expert took over), a non-finite chosen action (not executed: a fallback was) |
| eval/nonfinite_obs, eval/nonfinite_actions | the same over the evaluation episodes |
| train/loss | the novice's last minibatch MSE (mean over members) |
| data/size | dataset rows after this iteration's collection |
| data/demo_queries | expert calls the demonstrations that seeded the dataset took (one per live step of a fresh expert episode; 0 for recorded demonstrations, paid when they were recorded); the same in every iteration |
| iteration/active | 1 while the run runs; 0 for the iterations masked by the stop rule, which repeat the last active iteration's metrics |

Iteration i trains θ_i on the dataset (demonstrations + collections 0..i−1),
evaluates it, then collects with it. So the labels that produced θ_i are
those of collections j < i, and the "until solved" totals sum exactly those:

| name | meaning |
|---|---|
| run/solved | some iteration reached the solved reward |
| run/solved_iteration | first such i; −1 when not solved |
| run/switches_until_solved | Σ_{j < i*} collect/switches; −1 when not solved (0 is a real value) |
| run/expert_actions_until_solved | Σ_{j < i*} collect/expert_actions; −1 when not solved |
| run/labels_until_solved | Σ_{j < i*} collect/labels; −1 when not solved |
| run/expert_queries_until_solved | Σ_{j < i*} collect/expert_queries; −1 when not solved |
| run/best_eval_reward | max over active iterations of eval/reward (the paper's boxplots: `best_eval_reward`) |
| run/final_eval_reward | eval/reward of the last active iteration |
| run/highest_novice_fraction | max over active iterations of collect/novice_fraction (the paper's `highest_acting_percent`) |
| run/final_novice_fraction | collect/novice_fraction of the last active iteration |
| run/iterations_used | active iterations (the stop rule ends a run early) |
| run/demo_queries | data/demo_queries (the demonstrations' expert calls) |
| run/expert_queries | Σ over the active iterations of collect/expert_queries: the loop's expert calls of the whole run |
| run/nonfinite | 1 when any step of the run saw a non-finite observation, score or action, or a reward went NaN |

The until-solved totals sum iterations before the first solved one, so they
do not depend on the budget or the stop rule.

What a run cost the expert in all is run/demo_queries + run/expert_queries,
plus the calls of the tube it used (`tube/expert_calls` in a tube's
metadata, paid once per tube); the report's "Expert calls" table adds them.

The paper's Algorithm 1 orders an iteration the other way: collect, train,
evaluate. Its "expert actions until solved" (values 0 to 3.5, next to
hundreds of switches, in its appendix) fits the 0-based index of the
solving iteration under that order. Our evaluation of θ_i (i ≥ 1) is its
evaluation after collection i − 1, so its index is p = i* − 1; a novice
solved from the demonstrations alone (i* = 0) is, under its order, solved
after the first collection: p = 0. Its until-solved totals then sum the
collections j ≤ p (the same as ours for i* ≥ 1, one collection more for
i* = 0):

| name | meaning |
|---|---|
| run/paper_solved_index | p = max(i* − 1, 0); −1 when not solved |
| run/paper_switches_until_solved | Σ_{j ≤ p} collect/switches (hand-overs); −1 when not solved |
| run/paper_switches_until_solved_flag_diff | Σ_{j ≤ p} collect/switches_flag_diff; −1 when not solved |
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

NOT_SOLVED = -1
"""Value of the until-solved totals and of run/solved_iteration when no iteration solved."""


def _masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


def iteration_metrics(*, reward: jax.Array, alive: jax.Array, expert_acts: jax.Array, switched: jax.Array,
                      failed: jax.Array, score: jax.Array, labels: jax.Array, collect: np.ndarray,
                      solved_reward: float, queries_every_step: bool = False,
                      nonfinite: dict[str, jax.Array] | None = None) -> dict[str, jax.Array]:
    """Metrics of one iteration from its rollouts.

    Args:
      reward: (B, T) per step of the B parallel episodes, as are the next
        six (masked by `alive` already where it matters: reward,
        expert_acts, switched, failed, labels).
      alive: (B, T) 1.0 while an episode runs.
      expert_acts: (B, T) bool, the expert acted.
      switched: (B, T) bool, a hand-over.
      failed: (B, T) 1.0 at a failing done.
      score: (B, T) the gate's enter score.
      labels: (B, T) bool, the steps whose labels entered D.
      collect: (B,) static bool, which episodes are gated collections (the
        others evaluate the novice alone).
      solved_reward: the env's solved threshold.
      queries_every_step: static; the expert is asked at every alive
        collection step (an oracle gate, or every visited state labelled).
      nonfinite: {"obs", "scores", "actions"} -> (B, T) bool flags of alive steps.
    """
    collect = np.asarray(collect, bool)
    c, e = jnp.asarray(collect), jnp.asarray(~collect)
    returns = jnp.sum(reward, axis=1)
    failures = jnp.sum(failed, axis=1) > 0
    steps = jnp.sum(alive, axis=1)
    c_alive = (alive > 0) & c[:, None]
    finite = c_alive & jnp.isfinite(score)
    eval_reward = jnp.sum(jnp.where(e, returns, 0.0)) / max(int((~collect).sum()), 1)
    flags = {}
    for name, flag in (nonfinite or {}).items():
        flags[f"collect/nonfinite_{name}"] = jnp.sum(flag & c[:, None]).astype(jnp.int32)
        if name != "scores":
            flags[f"eval/nonfinite_{name}"] = jnp.sum(flag & e[:, None]).astype(jnp.int32)
    collect_steps = jnp.sum(jnp.where(c, steps, 0.0))
    collect_switched = jnp.where(c[:, None], switched, False)
    expert_steps = jnp.sum(jnp.where(c[:, None], expert_acts, False))
    return {
        "eval/reward": eval_reward,
        "eval/failures": jnp.sum(failures & e).astype(jnp.int32),
        "eval/solved": eval_reward >= solved_reward,
        "collect/reward": jnp.sum(jnp.where(c, returns, 0.0)) / max(int(collect.sum()), 1),
        "collect/switches": jnp.sum(collect_switched).astype(jnp.int32),
        "collect/switches_flag_diff": jnp.sum(collect_switched[:, 1:]).astype(jnp.int32),
        "collect/expert_actions": expert_steps.astype(jnp.int32),
        "collect/labels": jnp.sum(labels).astype(jnp.int32),
        "collect/expert_queries": (collect_steps if queries_every_step else expert_steps).astype(jnp.int32),
        "collect/novice_fraction": 1.0 - expert_steps / jnp.maximum(collect_steps, 1.0),
        "collect/failures": jnp.sum(failures & c).astype(jnp.int32),
        "collect/steps": collect_steps.astype(jnp.int32),
        "collect/score_mean": _masked_mean(score, finite),
        "collect/score_max": jnp.max(jnp.where(finite, score, -jnp.inf)),
        **flags,
    }


def run_totals(per_iteration: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """The run/* totals (see module docstring) from per-iteration metrics with a leading (I,) axis."""
    solved = per_iteration["eval/solved"]
    active = per_iteration.get("iteration/active", jnp.ones(solved.shape, bool))
    last = jnp.maximum(jnp.sum(active) - 1, 0)  # active iterations come first
    any_solved = jnp.any(solved)
    first = jnp.where(any_solved, jnp.argmax(solved), NOT_SOLVED).astype(jnp.int32)
    index = jnp.arange(solved.shape[0])
    paper_index = jnp.where(any_solved, jnp.maximum(first - 1, 0), NOT_SOLVED).astype(jnp.int32)

    def until(name: str, included: jax.Array | None = None) -> jax.Array:
        included = index < first if included is None else included
        total = jnp.sum(jnp.where(included, per_iteration[name], 0)).astype(jnp.int32)
        return jnp.where(any_solved, total, NOT_SOLVED)

    return {
        "run/solved": any_solved,
        "run/solved_iteration": first,
        "run/switches_until_solved": until("collect/switches"),
        "run/expert_actions_until_solved": until("collect/expert_actions"),
        "run/labels_until_solved": until("collect/labels"),
        "run/expert_queries_until_solved": until("collect/expert_queries"),
        "run/paper_solved_index": paper_index,
        "run/paper_switches_until_solved": until("collect/switches", index <= paper_index),
        "run/paper_switches_until_solved_flag_diff": until("collect/switches_flag_diff", index <= paper_index),
        "run/best_eval_reward": jnp.max(jnp.where(active, per_iteration["eval/reward"], -jnp.inf)),
        "run/final_eval_reward": per_iteration["eval/reward"][last],
        "run/highest_novice_fraction": jnp.max(jnp.where(active, per_iteration["collect/novice_fraction"], -jnp.inf)),
        "run/final_novice_fraction": per_iteration["collect/novice_fraction"][last],
        "run/iterations_used": jnp.sum(active).astype(jnp.int32),
        "run/nonfinite": _any_nonfinite(per_iteration),
        "run/expert_queries": jnp.sum(jnp.where(active, per_iteration["collect/expert_queries"], 0)).astype(jnp.int32),
        **({"run/demo_queries": per_iteration["data/demo_queries"][0].astype(jnp.int32)}
           if "data/demo_queries" in per_iteration else {}),
    }


def _any_nonfinite(per_iteration: dict[str, jax.Array]) -> jax.Array:
    counts = [jnp.sum(v) > 0 for k, v in per_iteration.items() if "/nonfinite_" in k]
    rewards = [~jnp.all(jnp.isfinite(per_iteration[k])) for k in ("eval/reward", "collect/reward") if k in per_iteration]
    return jnp.any(jnp.stack(counts + rewards)) if counts or rewards else jnp.asarray(False)


def until_solved_nan(metrics: dict, name: str = "run/switches_until_solved") -> np.ndarray:
    """An until-solved total as float with NaN where the run did not solve (for means over runs)."""
    value = np.asarray(metrics[name], dtype=np.float64)
    return np.where(np.asarray(metrics["run/solved"]), value, np.nan)
