"""The interactive loop of Algorithm 1 as one pure function `run(key, params) -> metrics`.

    gate = TubeGate(tube=tube)
    run = make_run(env, expert, gate=gate, config=LoopConfig(iterations=10))
    metrics = jax.jit(run)(key, RunParams(gate=gate.params()))
    grid = jax.jit(jax.vmap(run))(keys, stack([...]))         # seeds x thresholds at once

One `jax.jit` of `run` covers everything: the expert demonstrations that
seed the dataset, and for each iteration i (a `lax.scan`):

  1. train the novice θ_i on the dataset (MSE, Adam; warm start or from scratch);
  2. update the gate (LazyDAgger/SafeDAgger: retrain the doubt classifier);
  3. roll out, in one vmapped `lax.scan` over T steps, E evaluation episodes
     of θ_i alone and the gated collection episodes of Algorithm 1, each
     step through `loop.step` (the gate, the mode logic, the executed action);
  4. add the collection's expert labels to the dataset.

The run stops (Algorithm 1's "while not converged") once the novice has
been solved in `LoopConfig.stop_after_solved` consecutive evaluations: the
remaining iterations of the budget are masked (iteration/active = 0).

The same run split into its pieces (`make_program`: demonstrate, start, one
iteration, finish) is what `loop.drive` compiles and calls from the host, iteration by
iteration, with progress between the calls and no host callback inside any
program (so every program can be kept in the persistent compilation cache).

An episode ends at the first `done`; the env protocol
(`envs.protocol.failure`) tells a failure from a truncation or a success.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env
from flax import struct

from tubedagger.envs.registry import env_name_of, env_spec
from tubedagger.envs.rollout import Policy, Trajectory, episode, unroll
from tubedagger.envs.state import observation_size, physical_state, state_size
from tubedagger.experts.checkpoint import Expert
from tubedagger.loop.buffer import Buffer
from tubedagger.loop.config import LoopConfig
from tubedagger.loop.core import (IterationCore, IterationKeys, after_iteration, check_demo_shapes, check_keep_novice,
                                  episode_length_of, kept_novice, kept_start, run_keys, solved_reward_of, stopped)
from tubedagger.loop.gates import Gate, LoopSpec
from tubedagger.loop.metrics import run_totals
from tubedagger.loop.novice import NoviceState
from tubedagger.loop.params import RunParams
from tubedagger.loop.step import StepRecord, episode_randomness, episode_start

Run = Callable[[jax.Array, RunParams], dict]


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Setup:
    """The static pieces of one run, checked once by `make_run`."""

    env: Env
    expert: Expert
    expert_policy: Policy
    core: IterationCore
    """The pieces of Algorithm 1 both drivers share (gate, novice, config, spec, the collect mask)."""
    horizon: int
    demos: Trajectory | None
    unsafe: np.ndarray | None = None
    """(U, 2k) unsafe boxes [lo_1..lo_k, hi_1..hi_k] over the first k observation entries, or None."""
    slice_meets: np.ndarray | None = None
    """(T_tube,) bool: tube slice s meets an unsafe box (a gate with a tube only), or None."""


    @property
    def gate(self) -> Gate:
        return self.core.gate

    @property
    def config(self) -> LoopConfig:
        return self.core.config

    @property
    def spec(self) -> LoopSpec:
        return self.core.spec


@struct.dataclass(kw_only=True)
class _UnsafeRecord(StepRecord):
    """A StepRecord with the unsafe-set flags of a run that names unsafe boxes."""

    unsafe_state: jax.Array
    """() bool, a live step whose observation lies in an unsafe box."""
    unsafe_slice: jax.Array
    """() bool, a live step whose compared tube slice meets an unsafe box."""


def check_unsafe(boxes, obs_size: int) -> np.ndarray:
    """The unsafe boxes as a float32 (U, 2k) array; ValueError naming the problem (shape, k, order, finite)."""
    try:
        array = np.asarray(boxes, np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"unsafe boxes {boxes!r} are not a table of numbers ({error}); allowed: rows "
                         "[lo_1..lo_k, hi_1..hi_k]") from None
    if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] % 2 or not 1 <= array.shape[1] // 2 <= obs_size:
        raise ValueError(f"unsafe boxes have shape {array.shape}; allowed: (U, 2k) rows [lo_1..lo_k, hi_1..hi_k] "
                         f"with U >= 1 and 1 <= k <= {obs_size} (the observation size)")
    if not np.isfinite(array).all():
        row, column = (int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise ValueError(f"unsafe box {row} = {array[row].tolist()} has entry {column} = {float(array[row, column])}; "
                         "allowed: finite numbers")
    k = array.shape[1] // 2
    bad = np.flatnonzero((array[:, :k] > array[:, k:]).any(axis=1))
    if bad.size:
        raise ValueError(f"unsafe box {bad[0]} = {array[bad[0]].tolist()} has lo > hi; allowed: lo <= hi per entry")
    return array.astype(np.float32)


def _check_expert(env: Env, expert: Expert, config: LoopConfig) -> None:
    inferred = env_name_of(env)
    if expert.env_name and inferred and expert.env_name != inferred:
        raise ValueError(f"expert is for env {expert.env_name!r} but the env is {inferred!r}; "
                         f"allowed: an expert trained on {inferred!r}")
    expert.check_env(env)  # CheckpointError (a ValueError) naming both sizes
    if config.obs_normalizer == "expert" and expert.normalizer is None:
        raise ValueError("obs_normalizer = 'expert' scales the novice's inputs by the expert's observation "
                         "statistics, and this expert has none; allowed for it: 'none' or 'demos'")


def _episode_length(env: Env, config: LoopConfig) -> int:
    length = getattr(env, "episode_length", None)
    return episode_length_of(config, length if isinstance(length, int) else None,
                             missing="the env has no episode_length (not an EpisodeWrapper)")


def _solved_reward(expert: Expert, config: LoopConfig) -> float:
    return solved_reward_of(config, env_spec(expert.env_name).solved_reward if expert.env_name else None,
                            missing="the expert names no env")


def _state_size(env: Env) -> int | None:
    """n of the env's physical state, or None for an env outside the env protocol (no state tubes then)."""
    try:
        return state_size(env)
    except TypeError:
        return None


def _setup(env: Env, expert: Expert, gate: Gate, config: LoopConfig, demos: Trajectory | None,
           unsafe=None) -> _Setup:
    _check_expert(env, expert, config)
    obs_size, action_size = observation_size(env), int(env.action_size)  # traced: Brax runs reset eagerly
    spec = LoopSpec(obs_size=obs_size, action_size=action_size, action_low=config.action_low,
                    action_high=config.action_high, state_size=_state_size(env))
    gate.check(spec)
    horizon = _episode_length(env, config)
    if demos is not None:
        check_demo_shapes(demos.obs, demos.action, demos.alive, spec)
        demo_rows = int(np.prod(demos.obs.shape[:2]))
    else:
        demo_rows = config.expert_episodes * horizon
    core = IterationCore.build(gate, config, spec, solved_reward=_solved_reward(expert, config), demo_rows=demo_rows,
                               horizon=horizon)
    boxes = meets = None
    if unsafe is not None:
        boxes = check_unsafe(unsafe, obs_size)
        if hasattr(gate, "compared_slice") and hasattr(gate, "tube"):
            from tubedagger.tube.containment import boxes_intersect

            meets = np.asarray(boxes_intersect(gate.tube, boxes)).any(axis=1)  # exact, on the host, once
    return _Setup(unsafe=boxes, slice_meets=meets, env=env, expert=expert,
                  expert_policy=expert.policy(deterministic=True), core=core, horizon=horizon, demos=demos)


Demonstrations = tuple
"""(obs (E, T, obs_size), expert labels (E, T, action_size), alive (E, T), reward (E, T), () int32 expert calls
they took) of one run: the E episodes of T steps that seed its dataset; or None when nothing seeds it."""


def _demonstrate(s: _Setup, key: jax.Array) -> Demonstrations | None:
    """The demonstrations of the run with key `key` (its demonstrations key, `run_keys`); no gate in them.

    Labelled by the (deterministic) expert. Fresh expert episodes cost one
    call per live step; given `demos` were paid for when they were recorded
    and cost the loop none.
    """
    demo_key = run_keys(key, s.config.iterations)[0]
    no_calls = jnp.zeros((), jnp.int32)
    if s.demos is not None:
        trajs, calls = s.demos, no_calls
    elif s.config.expert_episodes > 0:
        keys = jax.random.split(demo_key, s.config.expert_episodes)
        trajs = jax.vmap(lambda k: episode(s.env, s.expert_policy, k, s.horizon))(keys)
        calls = jnp.sum(trajs.alive > 0).astype(jnp.int32)
    else:
        return None
    rows = trajs.obs.reshape(-1, s.spec.obs_size)
    labels = jax.vmap(lambda o: s.expert_policy(o, demo_key))(rows).reshape(trajs.obs.shape[:2] + (-1,))
    return trajs.obs, labels, trajs.alive, trajs.reward, calls


def _seed_buffer(s: _Setup, key: jax.Array, demonstrations: Demonstrations | None) -> tuple[Buffer, jax.Array]:
    """(the dataset before the first iteration, () int32 the expert calls it took), from `_demonstrate`'s."""
    if demonstrations is None:
        return s.core.empty_buffer(), jnp.zeros((), jnp.int32)
    obs, labels, alive, reward, calls = demonstrations
    return s.core.seed(key, obs, labels, alive, reward), calls


def _episode(s: _Setup, novice_state: NoviceState, gate_state: Any, params: RunParams, iteration: jax.Array,
             episode_key: jax.Array, is_collect: jax.Array) -> StepRecord:
    """One episode of T steps (gated when `is_collect`); a StepRecord with a leading (T,) axis."""
    reset_key, gate_keys, unit_noise = episode_randomness(episode_key, s.horizon, s.spec.action_size)

    def act(episode_state, env_state, alive, inputs):
        t, k_gate, noise = inputs
        obs = env_state.obs
        expert_action = s.expert_policy(obs, k_gate)  # deterministic: the key is unused
        episode_state, decision, action, bad_action = s.core.policy_step(
            novice_state, gate_state, params, episode_state, obs=obs, expert_action=expert_action, t=t,
            iteration=iteration, key=k_gate, unit_noise=noise, gated=is_collect,
            state=physical_state(s.env, env_state) if s.gate.needs_state else None)
        live = alive > 0
        extra = {} if s.unsafe is None else _unsafe_flags(s, obs, episode_state, t, live)
        extra.update(expert_action=expert_action, expert_acts=decision.expert_acts & live,
                     switched=decision.switched & live, score=decision.score,
                     nonfinite_obs=~jnp.all(jnp.isfinite(obs)) & live,
                     nonfinite_score=decision.nonfinite_score & live, nonfinite_action=bad_action & live)
        return episode_state, action, extra

    steps = (jnp.arange(s.horizon, dtype=jnp.int32), gate_keys, unit_noise)
    _, out = unroll(s.env, s.env.reset(reset_key), act, steps, carry=episode_start(s.gate), failures=True,
                    pack=True)
    return (StepRecord if s.unsafe is None else _UnsafeRecord)(
        obs=out.obs, action=out.action, reward=out.reward, alive=out.alive, failed=out.failed, **out.extra)


def _unsafe_flags(s: _Setup, obs: jax.Array, episode_state, t: jax.Array, live: jax.Array) -> dict:
    """{unsafe_state, unsafe_slice} of one step (both () bool, live steps only)."""
    boxes = jnp.asarray(s.unsafe)
    k = boxes.shape[1] // 2
    inside = jnp.any(jnp.all((obs[:k] >= boxes[:, :k]) & (obs[:k] <= boxes[:, k:]), axis=1))
    meets = jnp.asarray(False)
    if s.slice_meets is not None:
        index = s.gate.compared_slice(episode_state.gate, t)
        table = jnp.asarray(s.slice_meets)
        meets = (index < table.shape[0]) & table[jnp.clip(index, 0, table.shape[0] - 1)]  # no slice past the horizon
    return {"unsafe_state": inside & live, "unsafe_slice": meets & live}


def _rollout(s: _Setup, key, novice_state, gate_state, params: RunParams, iteration) -> StepRecord:
    """All B episodes of an iteration in parallel; every field with a leading (B, T) shape."""
    keys = jax.random.split(key, s.core.collect.shape[0])
    return jax.vmap(lambda k, c: _episode(s, novice_state, gate_state, params, iteration, k, c))(
        keys, jnp.asarray(s.core.collect))


def _iteration(s: _Setup, params: RunParams, carry, inputs):
    """One iteration of Algorithm 1 (see the module docstring); a `lax.scan` body."""
    novice_state, gate_state, buffer, demo_calls = carry
    i, k = inputs
    keys = IterationKeys.of(k)
    novice_state, gate_state, loss = s.core.train_and_update(params, novice_state, gate_state, buffer, keys)
    out = _rollout(s, keys.rollout, novice_state, gate_state, params, i)
    gate_state, buffer, metrics = s.core.add_episodes(params, novice_state, gate_state, buffer, out, keys, loss, i)
    metrics["data/demo_queries"] = demo_calls
    if s.unsafe is not None:  # collection steps only: what the gated loop met
        gated = jnp.asarray(s.core.collect)[:, None]
        metrics["collect/unsafe_states"] = jnp.sum(out.unsafe_state & gated).astype(jnp.int32)
        metrics["collect/unsafe_slices"] = jnp.sum(out.unsafe_slice & gated).astype(jnp.int32)
    return (novice_state, gate_state, buffer, demo_calls), metrics


def _iteration_or_stopped(s: _Setup, params: RunParams, carry, inputs):
    """An iteration, or, once the run has been solved `stop_after_solved` times in a row, a masked one.

    A masked iteration trains nothing and collects nothing: it repeats the
    last active iteration's metrics (its novice is the run's final one) with
    iteration/active = 0. Under vmap `lax.cond` computes both branches; the
    results are the same. The carry: (state, last metrics, streak, kept: `loop.core.kept_start`).
    """
    state, last, streak, kept = carry
    active = ~_stopped(s, streak)
    state, metrics = jax.lax.cond(active, lambda: _iteration(s, params, state, inputs), lambda: (state, last))
    streak, kept = after_iteration(streak, kept, active=active, metrics=metrics, novice_params=state[0].params)
    return (state, metrics, streak, kept), {**metrics, "iteration/active": active}


def _stopped(s: _Setup, streak: jax.Array) -> jax.Array:
    """() bool: the stop rule has ended the run (`loop.core.stopped`)."""
    return jnp.asarray(stopped(s.config, streak))


def _totals(s: _Setup, per_iteration: dict) -> dict:
    """run/* totals, with the unsafe-set counts summed over the active iterations when the run names boxes."""
    totals = run_totals(per_iteration)
    if s.unsafe is not None:
        active = per_iteration["iteration/active"]
        for name in ("unsafe_states", "unsafe_slices"):
            totals[f"run/{name}"] = jnp.sum(jnp.where(active, per_iteration[f"collect/{name}"], 0)).astype(jnp.int32)
    return totals


@dataclasses.dataclass(frozen=True)
class Program:
    """One run of Algorithm 1 as four pure pieces for a host-driven loop, each jittable and vmappable:

        demonstrations = program.demonstrate(key)                  # no gate: the same for every gate
        carry, keys = program.start(key, params, demonstrations)   # keys: (iterations, 2)
        for i in range(program.iterations):
            carry, metrics, active, stopped = program.iterate(carry, params, i, keys[i])
            out[i] = {**metrics, "iteration/active": active} if active else {**out[i - 1], inactive}
        result = program.finish(carry, stacked out)               # {**out, run/* totals, "dataset", "novice"}

    An inactive iteration (the stop rule ended the run) keeps the carry as
    it was and repeats the last output, as `make_run`'s masked scan
    iterations do; once `stopped`, every later one is inactive, so a driver
    need not compute them. `loop.drive` does this for a batch of runs; it
    computes the numbers `make_run` computes (tests/loop/test_drive.py).
    Unlike `make_run`'s scan, `iterate` needs no carry of the last metrics,
    so building it traces the iteration once, not twice.
    """

    demonstrate: Callable[[jax.Array], Demonstrations | None]
    """key -> the run's demonstrations (`_demonstrate`): they depend on the env, the expert, T, the number of
    expert episodes (or the given demos) and the key only, so programs of several gates can share them."""
    start: Callable[[jax.Array, RunParams, Demonstrations | None], tuple[Any, jax.Array]]
    iterate: Callable[[Any, RunParams, jax.Array, jax.Array], tuple[Any, dict, jax.Array, jax.Array]]
    """(carry, params, i, key) -> (carry, this iteration's metrics, () bool active, () bool stopped after it)."""
    finish: Callable[[Any, dict], dict]
    iterations: int
    demonstrations_id: tuple = ()
    """What `demonstrate` depends on besides its key and the env and expert (T, the expert episodes, or the
    given demos' digest): two programs of one env and expert with equal ids demonstrate the same."""


def _start(s: _Setup, key: jax.Array, params: RunParams, demonstrations: Demonstrations | None):
    """((novice, gate, buffer, the demonstrations' expert calls) before the first iteration, (iterations, 2) keys)."""
    if not isinstance(params, RunParams):
        raise TypeError(f"run takes RunParams(gate=..., loop=...), got {type(params).__name__}")
    demo_key, novice_key, gate_key, iteration_keys = run_keys(key, s.config.iterations)
    buffer, demo_calls = _seed_buffer(s, demo_key, demonstrations)
    stats = s.expert.normalizer  # None for a policy expert without observation statistics
    novice_state, gate_state = s.core.init(novice_key, gate_key, buffer,
                                           None if stats is None else (stats.mean, stats.std))
    return (novice_state, gate_state, buffer, demo_calls), iteration_keys


def _demonstrations_id(s: _Setup) -> tuple:
    if s.demos is None:
        return ("episodes", s.horizon, s.config.expert_episodes)
    import hashlib

    return ("given", hashlib.sha256(b"".join(np.ascontiguousarray(np.asarray(leaf)).tobytes()
                                            for leaf in jax.tree_util.tree_leaves(s.demos))).hexdigest())


def make_program(env: Env, expert: Expert, *, gate: Gate, config: LoopConfig = LoopConfig(),
                 demos: Trajectory | None = None, keep_novice: str | None = None, unsafe=None) -> Program:
    """The run of `make_run` (same arguments) as a `Program` for a host-driven loop (`loop.drive`)."""
    s = _setup_checked(env, expert, gate, config, demos, keep_novice, unsafe)

    def start(key: jax.Array, params: RunParams, demonstrations: Demonstrations | None):
        state, keys = _start(s, key, params, demonstrations)
        return (state, jnp.zeros((), jnp.int32), kept_start(state[0].params, keep_novice)), keys

    def iterate(carry, params: RunParams, i: jax.Array, key: jax.Array):
        state, streak, kept = carry
        active = ~_stopped(s, streak)
        new_state, metrics = _iteration(s, params.as_arrays(), state, (i, key))
        # What `lax.cond` computes under vmap: both branches, then a select per run.
        state = jax.tree_util.tree_map(lambda new, old: jnp.where(active, new, old), new_state, state)
        streak, kept = after_iteration(streak, kept, active=active, metrics=metrics, novice_params=state[0].params)
        return (state, streak, kept), metrics, active, _stopped(s, streak)

    def finish(carry, per_iteration: dict) -> dict:
        state, _, kept = carry
        return _outputs(s, per_iteration, state[0], state[2], kept, keep_novice)

    return Program(demonstrate=lambda key: _demonstrate(s, key), start=start, iterate=iterate, finish=finish,
                   iterations=config.iterations, demonstrations_id=_demonstrations_id(s))


def _setup_checked(env, expert, gate, config, demos, keep_novice, unsafe) -> _Setup:
    check_keep_novice(keep_novice)
    return _setup(env, expert, gate, config, demos, unsafe)


def _outputs(s: _Setup, per_iteration: dict, novice_state: NoviceState, buffer: Buffer, kept: dict,
             keep_novice: str | None) -> dict:
    """The run's output: per-iteration metrics, run/* totals, "dataset" (the final D), and "novice" with
    `keep_novice`."""
    out = {**per_iteration, **_totals(s, per_iteration), "dataset": buffer}
    novice = kept_novice(novice_state, kept, keep_novice)
    return out if novice is None else {**out, "novice": novice}


def make_run(env: Env, expert: Expert, *, gate: Gate, config: LoopConfig = LoopConfig(),
             demos: Trajectory | None = None, keep_novice: str | None = None, unsafe=None) -> Run:
    """Build `run(key, params) -> metrics` for one env, expert and gate.

    Args:
      env: a Brax `Env` (e.g. `make_env(name)`), stepped without auto-reset;
        early dones are classified through the env protocol.
      expert: its expert; its deterministic policy labels and supervises.
      gate: a `Gate` (see `loop.algorithms` for the registered ones).
      config: static shapes and counts.
      demos: expert trajectories (N, T', ...) that seed the dataset (e.g.
        those the tube was built from); None draws `config.expert_episodes`
        fresh deterministic expert episodes inside `run`.
      keep_novice: None, or "final" / "best" (`loop.novice.NOVICE_KEEP`):
        the output also holds "novice" = {"params": the MLP params with a
        leading (1,) member axis, "obs_mean", "obs_std": (obs_size,)} of the
        last active iteration's novice, or of the first iteration with the
        best evaluation reward; `loop.novice.novice_expert` turns it into an
        expert checkpoint. None (the default) keeps no novice.
      unsafe: None, or unsafe boxes (U, 2k) rows [lo_1..lo_k, hi_1..hi_k] over
        the first k observation entries (the paper's optional check). Each
        iteration then counts the live collection steps whose state lies in
        a box ("collect/unsafe_states") and, for a gate with a tube, whose
        compared slice (the aligner's) meets a box, decided exactly on the
        host ("collect/unsafe_slices"); run/unsafe_states and
        run/unsafe_slices sum them over the active iterations.

    Returns:
      run(key, params: RunParams) -> {name: array}: per-iteration metrics
      with a leading (iterations,) axis and run/* totals (see
      `tubedagger.loop.metrics`), "dataset": the final aggregated dataset D
      (a `loop.buffer.Buffer`: its first `size` rows, each with who acted,
      its iteration, episode, step and reward; `loop.buffer.buffer_rows`
      reads them out), plus "novice" with `keep_novice`. Pure:
      jit it, vmap it over keys and/or params. It carries no host callback,
      so its compiled program can enter the persistent compilation cache;
      for progress between iterations, run its `make_program` with
      `loop.drive.run_batch`.

    Raises:
      ValueError: an expert for another env or with other sizes, a tube of
        the wrong dimension, bad demos, or an empty dataset for BC.
    """
    s = _setup_checked(env, expert, gate, config, demos, keep_novice, unsafe)

    def run(key: jax.Array, params: RunParams) -> dict:
        state, keys = _start(s, key, params, _demonstrate(s, key))
        params = params.as_arrays()
        iters = jnp.arange(config.iterations, dtype=jnp.int32)
        # The metrics' structure, for the carry of the last active iteration's metrics.
        shapes = jax.eval_shape(lambda: _iteration(s, params, state, (iters[0], keys[0]))[1])
        last = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
        carry = (state, last, jnp.zeros((), jnp.int32), kept_start(state[0].params, keep_novice))
        final, per_iteration = jax.lax.scan(lambda c, x: _iteration_or_stopped(s, params, c, x), carry, (iters, keys))
        return _outputs(s, per_iteration, final[0][0], final[0][2], final[3], keep_novice)

    return run


def vmap_grid(run: Run) -> Callable[[jax.Array, RunParams], dict]:
    """grid(keys (S, 2), params with (C,) leaves) -> metrics with a leading (S, C) shape."""
    return jax.vmap(jax.vmap(run, in_axes=(None, 0)), in_axes=(0, None))
