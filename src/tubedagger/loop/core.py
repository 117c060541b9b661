"""The iteration core of Algorithm 1: the pure pieces both drivers call, in one order, with one key schedule.

    core = IterationCore(gate=gate, novice=novice, config=config, spec=spec, collect=collect,
                         solved_reward=solved_reward)
    demo_key, novice_key, gate_key, iteration_keys = run_keys(key, config.iterations)
    buffer = core.seed(demo_key, obs, labels, alive, reward)          # the demonstrations into D
    novice_state, gate_state = core.init(novice_key, gate_key, buffer, expert_stats)
    for i, k in enumerate(iteration_keys):                            # until `stopped(config, streak)`
        keys = IterationKeys.of(k)
        novice_state, gate_state, loss = core.train_and_update(params, novice_state, gate_state, buffer, keys)
        episodes = ...   # the driver's B episodes, each step through core.policy_step, keyed by keys.rollout
        gate_state, buffer, metrics = core.add_episodes(params, novice_state, gate_state, buffer, episodes, keys,
                                                        loss, i)

The compiled loop (`loop.run`) calls these inside its traced scan; the host
driver (`host.driver`) calls them jitted, around episodes it steps in
Python. What differs between the two is only where the episodes come from
(a traced Brax env, or an env and an expert the host steps) and how the
horizon and the solved reward are found. tests/loop/test_drivers_agree.py
checks that the two give the same metrics for the same keys, for every gate.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tubedagger.loop.buffer import Buffer, buffer_add, buffer_init
from tubedagger.loop.config import LoopConfig
from tubedagger.loop.gates import Gate, LoopSpec
from tubedagger.loop.metrics import iteration_metrics
from tubedagger.loop.novice import NOVICE_KEEP, Novice, NoviceState, input_scaling
from tubedagger.loop.params import RunParams
from tubedagger.loop.step import Decision, EpisodeState, gated_step


def run_keys(key: jax.Array, iterations: int) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(demonstrations key, novice key, gate key, per-iteration keys (iterations, 2)) of a run's key."""
    demo_key, novice_key, gate_key, loop_key = jax.random.split(key, 4)
    return demo_key, novice_key, gate_key, jax.random.split(loop_key, iterations)


@struct.dataclass
class IterationKeys:
    """The keys of one iteration: the novice's re-init (without warm start), its training, the gate's
    update, the episodes (one key per episode, split from `rollout`), the holdout draw of the new labels."""

    init: jax.Array
    train: jax.Array
    gate: jax.Array
    rollout: jax.Array
    holdout: jax.Array

    @classmethod
    def of(cls, key: jax.Array) -> "IterationKeys":
        return cls(*jax.random.split(key, 5))

    @property
    def observe(self) -> jax.Array:
        """The gate's key after the episodes (`Gate.observe`), folded from its update key."""
        return jax.random.fold_in(self.gate, 1)


def stopped(config: LoopConfig, streak):
    """Whether the stop rule has ended the run: solved in `stop_after_solved` evaluations in a row
    (`streak`: a Python int or a traced () int; the answer is of the same kind)."""
    patience = config.stop_after_solved
    return False if patience is None else streak >= patience


# -- the run skeleton: what every driver does around the iterations -------------------------------------------
#
#     streak, kept = 0, kept_start(novice_state.params, keep_novice)
#     for each iteration:                           # a lax.scan, a host-driven batch, or a Python loop
#         active = not stopped(config, streak)      # once stopped, an iteration is masked: its outputs repeat
#         ...the iteration, or the last outputs...  # the last active one's, iteration/active = 0
#         streak, kept = after_iteration(streak, kept, active=..., metrics=..., novice_params=...)
#     out["novice"] = kept_novice(final novice state, kept, keep_novice)
#
# The compiled loop (`loop.run`), its pieces (`loop.run.make_program`, driven by `loop.drive`) and the host
# driver (`host.driver`) call these; tests/loop/test_drivers_agree.py runs both drivers past the stop rule.


def check_keep_novice(keep_novice: str | None) -> None:
    """ValueError unless `keep_novice` is None or one of `loop.novice.NOVICE_KEEP`."""
    if keep_novice is not None and keep_novice not in NOVICE_KEEP:
        raise ValueError(f"keep_novice = {keep_novice!r}; allowed: None, {', '.join(NOVICE_KEEP)}")


def kept_start(novice_params, keep_novice: str | None) -> dict:
    """What the skeleton carries for `keep_novice`: {} (nothing to track), or for "best" {"reward": () -inf,
    "params": the novice's params} (the best evaluation reward so far and its novice)."""
    if keep_novice != "best":
        return {}
    return {"reward": jnp.asarray(-jnp.inf, jnp.float32), "params": novice_params}


def after_iteration(streak, kept: dict, *, active, metrics: dict, novice_params) -> tuple[Any, dict]:
    """(solved streak, kept) after an iteration: the streak of solved evaluations in a row (the stop rule's),
    and the best novice (the first iteration with the best evaluation reward wins ties). An inactive
    (masked) iteration changes neither. Traced or on the host, batched or not (active () or (C,))."""
    streak = jnp.where(active, jnp.where(metrics["eval/solved"], streak + 1, 0), streak)
    if kept:
        better = active & (metrics["eval/reward"] > kept["reward"])
        kept = {"reward": jnp.where(better, metrics["eval/reward"], kept["reward"]),
                "params": jax.tree_util.tree_map(lambda new, old: jnp.where(_along(better, new), new, old),
                                                 novice_params, kept["params"])}
    return streak, kept


def _along(flags, value):
    """(C,) or () flags shaped to broadcast against a (C, ...) or (...) value."""
    return jnp.reshape(flags, jnp.shape(flags) + (1,) * (jnp.ndim(value) - jnp.ndim(flags)))


def kept_novice(novice_state: NoviceState, kept: dict, keep_novice: str | None) -> dict | None:
    """The run's "novice" output for `keep_novice` ("final": the last active iteration's, "best": the kept
    one), or None: {"params" (a leading (members,) axis), "obs_mean", "obs_std" (obs_size,)}."""
    if keep_novice is None:
        return None
    params = kept["params"] if keep_novice == "best" else novice_state.params
    return {"params": params, "obs_mean": novice_state.obs_mean, "obs_std": novice_state.obs_std}


def episode_length_of(config: LoopConfig, found, *, missing: str) -> int:
    """The horizon T: `config.episode_length`, else the env's own (`found`, None where it has none: then a
    ValueError that says `missing` and what to set)."""
    if config.episode_length is not None:
        return config.episode_length
    if not isinstance(found, (int, np.integer)) or isinstance(found, bool):
        raise ValueError(f"{missing}; set LoopConfig.episode_length")
    return int(found)


def solved_reward_of(config: LoopConfig, found, *, missing: str) -> float:
    """The solved reward: `config.solved_reward`, else the env's own (`found`, None where it has none: then a
    ValueError that says `missing` and what to set)."""
    if config.solved_reward is not None:
        return float(config.solved_reward)
    if found is None:
        raise ValueError(f"{missing}; set LoopConfig.solved_reward")
    return float(found)


def finite_rows(obs, actions) -> jax.Array:
    """(...,) bool: rows whose observation and action are finite. A NaN row must never reach the dataset:
    one would turn the novice's parameters into NaN at its first gradient step."""
    return jnp.all(jnp.isfinite(obs), axis=-1) & jnp.all(jnp.isfinite(actions), axis=-1)


def check_demo_shapes(obs, actions, alive, spec: LoopSpec) -> None:
    """ValueError naming the array whose shape is not (N, T, obs_size), (N, T, action_size), (N, T)."""
    m, a = spec.obs_size, spec.action_size
    obs_shape, action_shape, alive_shape = (tuple(np.shape(x)) for x in (obs, actions, alive))
    if len(obs_shape) != 3 or obs_shape[-1] != m:
        raise ValueError(f"demos.obs has shape {obs_shape}; expected (N, T, {m}) for the env's {m} observations")
    if action_shape != obs_shape[:2] + (a,):
        raise ValueError(f"demos.actions has shape {action_shape}; expected {obs_shape[:2] + (a,)}")
    if alive_shape != obs_shape[:2]:
        raise ValueError(f"demos.alive has shape {alive_shape}; expected {obs_shape[:2]}")


def check_dataset(gate: Gate, config: LoopConfig, demo_rows: int) -> None:
    """ValueError for a gate that learns from the demonstrations only (BC) with none to learn from."""
    if not gate.interactive and demo_rows == 0:
        raise ValueError(f"gate {gate.name!r} learns from the expert demonstrations only, but the dataset is empty "
                         f"(expert_episodes = {config.expert_episodes}); allowed: expert_episodes >= 1 or non-empty "
                         "demos")


def dataset_capacity(gate: Gate, config: LoopConfig, *, demo_rows: int, horizon: int) -> int:
    """Rows of D: the demonstrations' and every collection step's label (or `config.buffer_capacity`)."""
    label_rows = config.iterations * config.collect_episodes * horizon if gate.interactive else 0
    return config.buffer_capacity or max(demo_rows + label_rows, 1)


def _where_in_episodes(shape: tuple[int, int]) -> dict:
    """{"episode", "step"}: (E * T,) int32, the episode index and step of each row of E episodes of T steps,
    flattened episode by episode (as `buffer_add` gets them)."""
    episodes, steps = shape
    return {"episode": jnp.repeat(jnp.arange(episodes, dtype=jnp.int32), steps),
            "step": jnp.tile(jnp.arange(steps, dtype=jnp.int32), episodes)}


@dataclasses.dataclass(frozen=True, kw_only=True)
class IterationCore:
    """The static pieces of Algorithm 1 that do not depend on how episodes are stepped."""

    gate: Gate
    novice: Novice
    config: LoopConfig
    spec: LoopSpec
    collect: np.ndarray
    """(B,) bool: the first `collect_episodes` episodes of an iteration are gated, the rest evaluate."""
    solved_reward: float
    capacity: int

    @classmethod
    def build(cls, gate: Gate, config: LoopConfig, spec: LoopSpec, *, solved_reward: float, demo_rows: int,
              horizon: int) -> "IterationCore":
        check_dataset(gate, config, demo_rows)
        return cls(gate=gate, config=config, spec=spec, solved_reward=solved_reward,
                   novice=Novice(obs_size=spec.obs_size, action_size=spec.action_size,
                                 hidden_sizes=config.hidden_sizes, members=gate.members,
                                 learning_rate=config.learning_rate),
                   collect=np.arange(config.collect_episodes + config.eval_episodes) < config.collect_episodes,
                   capacity=dataset_capacity(gate, config, demo_rows=demo_rows, horizon=horizon))

    @property
    def queries_every_step(self) -> bool:
        """The expert is asked at every live collection step: an oracle gate, or label-all (DAgger)."""
        return bool(self.gate.interactive and (self.gate.oracle or self.config.label_all))

    def empty_buffer(self) -> Buffer:
        return buffer_init(capacity=self.capacity, obs_size=self.spec.obs_size, action_size=self.spec.action_size)

    def seed(self, key: jax.Array, obs, labels, alive, reward=None) -> Buffer:
        """D before the first iteration: E demonstrations of T steps, obs (E, T, obs_size), their expert labels
        (E, T, action_size) in [-1, 1] units, alive (E, T), reward (E, T) or None (unknown: NaN); steps that
        are not alive or not finite are left out. Their rows are iteration 0, the expert acting."""
        m, a = self.spec.obs_size, self.spec.action_size
        shape = jnp.shape(alive)
        obs, labels = jnp.reshape(obs, (-1, m)), jnp.reshape(labels, (-1, a))
        mask = (jnp.reshape(alive, (-1,)) > 0) & finite_rows(obs, labels)
        holdout = jax.random.bernoulli(jax.random.fold_in(key, 1), self.gate.holdout_fraction, mask.shape)
        reward = jnp.full(shape, jnp.nan) if reward is None else jnp.asarray(reward)
        return buffer_add(self.empty_buffer(), obs, labels, mask, holdout, expert_acted=True, iteration=0,
                          **_where_in_episodes(shape), reward=reward.reshape(-1))

    def init(self, novice_key: jax.Array, gate_key: jax.Array, buffer: Buffer,
             expert_stats: tuple[Any, Any] | None) -> tuple[NoviceState, Any]:
        """(novice state, gate state) before the first iteration; the novice's input scaling is fixed here
        from `config.obs_normalizer` (`expert_stats`: the expert's (obs_mean, obs_std), for 'expert')."""
        stats = expert_stats if self.config.obs_normalizer == "expert" else None
        obs_mean, obs_std = input_scaling(self.config.obs_normalizer, buffer.obs, buffer.valid(), stats)
        novice_state = self.novice.init(novice_key, obs_mean=obs_mean, obs_std=obs_std)
        gate_state = self.gate.init(gate_key, spec=self.spec, buffer=buffer, obs_mean=obs_mean, obs_std=obs_std)
        return novice_state, gate_state

    def train_and_update(self, params: RunParams, novice_state: NoviceState, gate_state: Any, buffer: Buffer,
                         keys: IterationKeys) -> tuple[NoviceState, Any, jax.Array]:
        """Steps 1-2 of an iteration: train the novice on D (re-initialised first without warm start), then
        update the gate (LazyDAgger/SafeDAgger retrain their classifier); returns the loss (members,)."""
        c = self.config
        if not c.warm_start:
            novice_state = self.novice.reinit(novice_state, keys.init)
        novice_state, loss = self.novice.train(novice_state, keys.train, buffer, steps=c.train_steps,
                                               batch_size=c.batch_size)
        novice_fn = lambda o: jnp.clip(self.novice.action(novice_state, o), c.action_low, c.action_high)  # noqa: E731
        gate_state = self.gate.update(params.gate, gate_state, keys.gate, buffer=buffer, novice_fn=novice_fn,
                                      spec=self.spec,
                                      member_actions=lambda o: self.novice.member_actions(novice_state, o))
        return novice_state, gate_state, loss

    def policy_step(self, novice_state: NoviceState, gate_state: Any, params: RunParams, episode: EpisodeState, *,
                    obs, expert_action, t, iteration, key, unit_noise, gated, state=None, expert_take_over=None
                    ) -> tuple[EpisodeState, Decision, jax.Array, jax.Array]:
        """One step of an episode: the novice's proposal, the gate's decision, the executed action.

        Returns (next episode state, decision, the action to execute (action_size,), bool () whether the
        chosen action was not finite and a fallback is executed). `state`: the env's physical state (n,)
        for a gate that reads it, else ignored; `expert_take_over`: the expert's own flag, () float32 or
        None (`loop.gates.StepContext`).
        """
        members = self.novice.member_actions(novice_state, obs)
        proposed = jnp.clip(jnp.mean(members, axis=0), self.spec.action_low, self.spec.action_high)
        return gated_step(self.gate, params, gate_state, episode, spec=self.spec, obs=obs, proposed=proposed,
                          members=members, expert_action=expert_action, t=t, iteration=iteration, key=key,
                          unit_noise=unit_noise, gated=gated, state=state, expert_take_over=expert_take_over)

    def labels(self, episodes) -> jax.Array:
        """(B, T) bool: the steps whose expert action enters D: live collection steps where the expert
        acted (every live collection step with label-all), finite; none for a gate that is not interactive."""
        labels = (jnp.asarray(episodes.alive) > 0) & jnp.asarray(self.collect)[:, None]
        if not self.gate.interactive:
            return labels & False
        labels &= jnp.asarray(episodes.expert_acts) | self.config.label_all
        return labels & finite_rows(episodes.obs, episodes.expert_action)

    def add_episodes(self, params: RunParams, novice_state: NoviceState, gate_state: Any, buffer: Buffer, episodes,
                     keys: IterationKeys, loss: jax.Array, iteration) -> tuple[Any, Buffer, dict]:
        """Step 4 of iteration `iteration` (() int32, from 0): the episodes' labels into D, the gate's look at
        the episodes (`Gate.observe`), and the iteration's metrics.

        `episodes` has the fields of `loop.step.StepRecord` with a leading (B, T) shape (obs, expert_action,
        reward, alive, expert_acts, switched, failed, score, nonfinite_obs/score/action). Returns (gate state,
        D with the new labels, `loop.metrics.iteration_metrics` + train/loss, data/size and the gate's
        `diagnostics/<name>`).
        """
        m, a = self.spec.obs_size, self.spec.action_size
        labels = self.labels(episodes)
        holdout = jax.random.bernoulli(keys.holdout, self.gate.holdout_fraction, labels.shape)
        # Rows that are not labels never reach D (`buffer_add` drops them), whatever they hold (NaN included).
        # Each row keeps who acted (a label-all step where the novice acted is the novice's), its iteration
        # (0 is the demonstrations'), episode and step: the dataset out (`experiments.datasets`).
        buffer = buffer_add(buffer, jnp.asarray(episodes.obs).reshape(-1, m),
                            jnp.asarray(episodes.expert_action).reshape(-1, a), labels.reshape(-1),
                            holdout.reshape(-1), expert_acted=jnp.asarray(episodes.expert_acts).reshape(-1),
                            iteration=jnp.asarray(iteration, jnp.int32) + 1, **_where_in_episodes(labels.shape),
                            reward=jnp.asarray(episodes.reward).reshape(-1))
        metrics = iteration_metrics(
            reward=episodes.reward, alive=episodes.alive, expert_acts=episodes.expert_acts,
            switched=episodes.switched, failed=episodes.failed, score=episodes.score, labels=labels,
            collect=self.collect, solved_reward=self.solved_reward, queries_every_step=self.queries_every_step,
            nonfinite={"obs": episodes.nonfinite_obs, "scores": episodes.nonfinite_score,
                       "actions": episodes.nonfinite_action})
        metrics["train/loss"] = jnp.mean(loss)
        metrics["data/size"] = buffer.size
        gate_state = self.gate.observe(params.gate, gate_state, keys.observe, episodes=episodes,
                                       collect=jnp.asarray(self.collect), buffer=buffer, spec=self.spec,
                                       member_actions=lambda o: self.novice.member_actions(novice_state, o))
        for name, value in self.gate.diagnostics(params.gate, gate_state).items():
            metrics[f"diagnostics/{name}"] = jnp.asarray(value, jnp.float32).reshape(())
        return gate_state, buffer, metrics
