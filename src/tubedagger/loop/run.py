"""The interactive loop of Algorithm 1 as one pure function `run(key, hparams) -> metrics`.

    run = make_run(env, expert, gate=TubeGate(tube=tube), config=LoopConfig(iterations=10))
    metrics = jax.jit(run)(key, gate.default_hparams())
    grid = jax.jit(jax.vmap(run))(keys, HParams.stack([...]))      # seeds x thresholds at once

One `jax.jit` of `run` covers everything: the expert demonstrations that
seed the dataset, and for each iteration i (a `lax.scan`):

  1. train the novice θ_i on the dataset (MSE, Adam; warm start or from scratch);
  2. update the gate (LazyDAgger/SafeDAgger: retrain the doubt classifier);
  3. roll out, in one vmapped `lax.scan` over T steps, E evaluation episodes
     of θ_i alone and the gated collection episodes of Algorithm 1;
  4. add the collection's expert labels to the dataset;
  5. report the iteration's metrics to `progress_fn` (outside jit).

Per step of a collection episode: the gate scores the state, `mode_step`
decides who acts; the expert's action a* is labelled and ã ~ N(a*, σ²I),
clipped to the action bounds, is executed; otherwise the novice's (clipped)
action is. An episode ends at the first `done`; a done that is neither a
truncation (`info["truncation"]`) nor a success (`metrics["reached_goal"]`,
as nav2d reports it) counts as a failure.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env

from tubedagger.envs.registry import env_spec
from tubedagger.envs.rollout import Trajectory, episode
from tubedagger.experts.checkpoint import Expert
from tubedagger.loop.buffer import buffer_add, buffer_init
from tubedagger.loop.config import HParams, LoopConfig
from tubedagger.loop.gates import Gate, LoopSpec, StepContext
from tubedagger.loop.hysteresis import mode_init, mode_step
from tubedagger.loop.metrics import iteration_metrics, run_totals
from tubedagger.loop.novice import Novice

ProgressFn = Callable[[int, dict], None]
"""Called outside jit as progress_fn(iteration, {name: float}) after each iteration (once per run of a vmap)."""

Run = Callable[[jax.Array, HParams], dict]


def env_name_of(env: Env) -> str | None:
    """The registry name of an env's innermost class (nav2d or a Brax task), or None if unknown."""
    from brax import envs as brax_envs

    from tubedagger.envs.nav2d import Nav2D

    base = env.unwrapped
    if isinstance(base, Nav2D):
        return "nav2d"
    for name, cls in getattr(brax_envs, "_envs", {}).items():
        if type(base) is cls:
            return name
    return None


def _check_expert(env: Env, expert: Expert) -> None:
    inferred = env_name_of(env)
    if expert.env_name and inferred and expert.env_name != inferred:
        raise ValueError(f"expert is for env {expert.env_name!r} but the env is {inferred!r}; "
                         f"allowed: an expert trained on {inferred!r}")
    expert.check_env(env)  # CheckpointError (a ValueError) naming both sizes


def _episode_length(env: Env, config: LoopConfig) -> int:
    if config.episode_length is not None:
        return config.episode_length
    length = getattr(env, "episode_length", None)
    if not isinstance(length, int):
        raise ValueError("the env has no episode_length (not an EpisodeWrapper); set LoopConfig.episode_length")
    return length


def _solved_reward(expert: Expert, config: LoopConfig) -> float:
    if config.solved_reward is not None:
        return float(config.solved_reward)
    if not expert.env_name:
        raise ValueError("the expert names no env; set LoopConfig.solved_reward")
    return float(env_spec(expert.env_name).solved_reward)


def _check_demos(demos: Trajectory, obs_size: int, action_size: int) -> None:
    if demos.obs.ndim != 3 or demos.obs.shape[-1] != obs_size:
        raise ValueError(f"demos.obs has shape {demos.obs.shape}; expected (N, T, {obs_size})")
    if demos.action.shape[:2] != demos.obs.shape[:2] or demos.action.shape[-1] != action_size:
        raise ValueError(f"demos.action has shape {demos.action.shape}; expected {demos.obs.shape[:2] + (action_size,)}")
    if demos.alive.shape != demos.obs.shape[:2]:
        raise ValueError(f"demos.alive has shape {demos.alive.shape}; expected {demos.obs.shape[:2]}")


def _failed(state) -> jax.Array:
    """1.0 where a done state is a failure: not a truncation and not a success."""
    truncation = state.info.get("truncation", jnp.zeros_like(state.done))
    success = state.metrics.get("reached_goal", jnp.zeros_like(state.done))
    return state.done * (1.0 - truncation) * (1.0 - success)


def make_run(env: Env, expert: Expert, *, gate: Gate, config: LoopConfig = LoopConfig(),
             demos: Trajectory | None = None, progress_fn: ProgressFn | None = None) -> Run:
    """Build `run(key, hparams) -> metrics` for one env, expert and gate.

    Args:
      env: a Brax `Env` (e.g. `make_env(name)`), stepped without auto-reset.
      expert: its expert; its deterministic policy labels and supervises.
      gate: a `Gate` (TubeGate, LazyGate, SafeGate, EnsembleGate, DistanceGate, DAggerGate, BCGate).
      config: static shapes and counts.
      demos: expert trajectories (N, T', ...) that seed the dataset (e.g.
        those the tube was built from); None draws `config.expert_episodes`
        fresh deterministic expert episodes inside `run`.
      progress_fn: called outside jit after every iteration.

    Returns:
      run(key, hparams) -> {name: array}: per-iteration metrics with a
      leading (iterations,) axis and run/* totals (see `tubedagger.loop.metrics`).
      Pure: jit it, vmap it over keys and/or hparams.

    Raises:
      ValueError: an expert for another env or with other sizes, a tube of
        the wrong dimension, bad demos, or an empty dataset for BC.
    """
    _check_expert(env, expert)
    obs_size, action_size = int(env.observation_size), int(env.action_size)
    spec = LoopSpec(obs_size=obs_size, action_size=action_size, action_low=config.action_low,
                    action_high=config.action_high)
    gate.check(spec)
    horizon = _episode_length(env, config)
    solved_reward = _solved_reward(expert, config)
    if demos is not None:
        _check_demos(demos, obs_size, action_size)
        demo_rows = int(np.prod(demos.obs.shape[:2]))
    else:
        demo_rows = config.expert_episodes * horizon
    if not gate.interactive and demo_rows == 0:
        raise ValueError(f"gate {gate.name!r} learns from the expert demonstrations only, but the dataset is empty "
                         f"(expert_episodes = {config.expert_episodes}); allowed: expert_episodes >= 1 or non-empty demos")
    label_rows = config.iterations * config.collect_episodes * horizon if gate.interactive else 0
    capacity = config.buffer_capacity or max(demo_rows + label_rows, 1)

    expert_policy = expert.policy(deterministic=True)
    novice = Novice(obs_size=obs_size, action_size=action_size, hidden_sizes=config.hidden_sizes,
                    members=gate.members, learning_rate=config.learning_rate)
    # First the collection episodes, then the evaluation episodes, in one batch.
    collect = np.arange(config.collect_episodes + config.eval_episodes) < config.collect_episodes
    low, high = config.action_low, config.action_high

    def seed_buffer(key):
        buffer = buffer_init(capacity=capacity, obs_size=obs_size, action_size=action_size)
        if demos is not None:
            trajs = demos
        elif config.expert_episodes > 0:
            keys = jax.random.split(key, config.expert_episodes)
            trajs = jax.vmap(lambda k: episode(env, expert_policy, k, horizon))(keys)
        else:
            return buffer
        obs = trajs.obs.reshape(-1, obs_size)
        mask = trajs.alive.reshape(-1) > 0
        holdout = jax.random.bernoulli(jax.random.fold_in(key, 1), gate.holdout_fraction, mask.shape)
        # The demonstrations are labelled with the (deterministic) expert's own actions.
        labels = jax.vmap(lambda o: expert_policy(o, key))(obs)
        return buffer_add(buffer, obs, labels, mask, holdout)

    def input_scaling(buffer):
        """(obs_mean, obs_std), (obs_size,) each, per `config.obs_normalizer`."""
        if config.obs_normalizer == "expert":
            return (jnp.asarray(expert.normalizer.mean, jnp.float32),
                    jnp.maximum(jnp.asarray(expert.normalizer.std, jnp.float32), 1e-3))
        if config.obs_normalizer == "none" or demo_rows == 0:
            return jnp.zeros(obs_size), jnp.ones(obs_size)
        valid = buffer.valid()[:, None]
        count = jnp.maximum(jnp.sum(valid), 1)
        mean = jnp.sum(jnp.where(valid, buffer.obs, 0.0), 0) / count
        std = jnp.sqrt(jnp.sum(jnp.where(valid, (buffer.obs - mean) ** 2, 0.0), 0) / count)
        return mean, jnp.maximum(std, 1e-3)

    def rollout(key, novice_state, gate_state, hparams, iteration):
        """B parallel episodes of T steps; every output has a leading (B, T) shape."""
        enter_thr, leave_thr = gate.thresholds(hparams)

        def one_episode(episode_key, is_collect):
            reset_key, gate_key, noise_key = jax.random.split(episode_key, 3)
            # All of an episode's randomness is drawn up front, batched: threefry
            # inside the per-step scan would cost more than the env step (nav2d).
            gate_keys = jax.random.split(gate_key, horizon)
            unit_noise = jax.random.normal(noise_key, (horizon, action_size))

            def step(carry, inputs):
                state, mode, alive = carry
                t, k_gate, noise = inputs
                obs = state.obs
                members = novice.member_actions(novice_state, obs)
                proposed = jnp.clip(jnp.mean(members, axis=0), low, high)
                expert_action = expert_policy(obs, k_gate)  # deterministic: the key is unused
                ctx = StepContext(step=t, iteration=iteration, obs=obs, novice_action=proposed,
                                  member_actions=members, expert_action=expert_action, key=k_gate)
                score = gate.score(gate_state, ctx, hparams, spec=spec)
                next_mode, out = mode_step(mode, score.enter, score.leave,
                                           enter_threshold=enter_thr, leave_threshold=leave_thr)
                # Evaluation episodes (and BC) keep the novice in control throughout.
                gated = is_collect & gate.interactive
                expert_acts = out.expert_acts & gated
                noisy = expert_action + hparams.sigma * noise
                action = jnp.where(expert_acts, jnp.clip(noisy, low, high), proposed)
                next_state = env.step(state, action)
                live = alive > 0
                # One packed float row per step: XLA writes each scan output per step,
                # and eight small outputs cost more than the nav2d physics.
                record = jnp.concatenate([obs, expert_action, jnp.stack([
                    # where, not alive * reward: a finished nav2d episode can report an
                    # infinite reward (its potential inside a wall), and 0 * inf is NaN.
                    jnp.where(live, next_state.reward, 0.0),
                    alive,
                    (expert_acts & live).astype(jnp.float32),
                    (out.switched & gated & live).astype(jnp.float32),
                    alive * _failed(next_state),
                    jnp.asarray(score.enter, jnp.float32),
                ])])
                next_mode = jax.tree_util.tree_map(lambda a, b: jnp.where(gated, a, b), next_mode, mode)
                return (next_state, next_mode, alive * (1.0 - next_state.done)), record

            carry = (env.reset(reset_key), mode_init(), jnp.ones(()))
            steps = (jnp.arange(horizon, dtype=jnp.int32), gate_keys, unit_noise)
            return jax.lax.scan(step, carry, steps)[1]

        keys = jax.random.split(key, collect.shape[0])
        packed = jax.vmap(one_episode)(keys, jnp.asarray(collect))
        n, m = obs_size, action_size
        fields = ("reward", "alive", "expert_acts", "switched", "failed", "score")
        out = {"obs": packed[..., :n], "expert_action": packed[..., n:n + m]}
        out.update({name: packed[..., n + m + j] for j, name in enumerate(fields)})
        for name in ("expert_acts", "switched"):
            out[name] = out[name] > 0.5
        return out

    def run(key: jax.Array, hparams: HParams) -> dict:
        hparams = hparams.as_arrays()
        demo_key, novice_key, gate_key, loop_key = jax.random.split(key, 4)
        buffer = seed_buffer(demo_key)
        obs_mean, obs_std = input_scaling(buffer)
        novice_state = novice.init(novice_key, obs_mean=obs_mean, obs_std=obs_std)
        gate_state = gate.init(gate_key, spec=spec, buffer=buffer, obs_mean=obs_mean, obs_std=obs_std)

        def iteration_body(carry, inputs):
            novice_state, gate_state, buffer = carry
            i, k = inputs
            k_init, k_train, k_gate, k_roll, k_hold = jax.random.split(k, 5)
            if not config.warm_start:
                novice_state = novice.reinit(novice_state, k_init)
            novice_state, loss = novice.train(novice_state, k_train, buffer,
                                              steps=config.train_steps, batch_size=config.batch_size)
            novice_fn = lambda o: jnp.clip(novice.action(novice_state, o), low, high)  # noqa: E731
            gate_state = gate.update(gate_state, k_gate, buffer=buffer, novice_fn=novice_fn,
                                     hparams=hparams, spec=spec)
            out = rollout(k_roll, novice_state, gate_state, hparams, i)
            labels = out["alive"] > 0
            labels &= jnp.asarray(collect)[:, None]
            labels &= (out["expert_acts"] | config.label_all) if gate.interactive else False
            holdout = jax.random.bernoulli(k_hold, gate.holdout_fraction, labels.shape)
            buffer = buffer_add(buffer, out["obs"].reshape(-1, obs_size),
                                out["expert_action"].reshape(-1, action_size),
                                labels.reshape(-1), holdout.reshape(-1))
            metrics = iteration_metrics(reward=out["reward"], alive=out["alive"], expert_acts=out["expert_acts"],
                                        switched=out["switched"], failed=out["failed"], score=out["score"],
                                        labels=labels, collect=collect, solved_reward=solved_reward)
            metrics["train/loss"] = jnp.mean(loss)
            metrics["data/size"] = buffer.size
            if progress_fn is not None:
                jax.debug.callback(_report, i, metrics)
            return (novice_state, gate_state, buffer), metrics

        iters = jnp.arange(config.iterations, dtype=jnp.int32)
        _, per_iteration = jax.lax.scan(iteration_body, (novice_state, gate_state, buffer),
                                        (iters, jax.random.split(loop_key, config.iterations)))
        return {**per_iteration, **run_totals(per_iteration)}

    def _report(i, metrics):
        progress_fn(int(i), {name: float(np.asarray(value)) for name, value in metrics.items()})

    return run


def vmap_grid(run: Run) -> Callable[[jax.Array, HParams], dict]:
    """grid(keys (S, 2), hparams with (C,) leaves) -> metrics with a leading (S, C) shape."""
    return jax.vmap(jax.vmap(run, in_axes=(None, 0)), in_axes=(0, None))
