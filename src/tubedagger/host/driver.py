"""Algorithm 1 on an env the host steps (Gymnasium, a simulator's Python API, a real system).

    driver = HostDriver(env, expert, gate=TubeGate(tube=tube), config=LoopConfig(iterations=10))
    metrics = driver.run(seed=0, params=RunParams(gate=TubeGate.params(beta_minus=0.5, beta_plus=0.8)))

The same pieces as the compiled loop (`loop.run`), in the same order and
with the same keys: seed the dataset with expert demonstrations (or
recorded ones), fix the input scaling, init the novice and the gate; per
iteration train the novice, update the gate, run the collection and
evaluation episodes (`host.rollout`, each step through `loop.step`), add the
labels, compute `loop.metrics.iteration_metrics`; stop once solved
`stop_after_solved` times in a row (the rest of the budget is masked, as in
the compiled loop); `run_totals` at the end. The novice, the gate update and
the dataset are jitted once each; only the env and the expert run in Python.

Actions are in the loop's units [-1, 1] inside (see `host.spaces`): the
expert's answers are scaled in, the executed action is scaled out.

A tube over the physical state needs `state_fn` (`host.state`): the driver
learns the state size from it once (`LoopSpec.state_size`, checked against
the tube) and the rollout passes its answers to the gate.

`collect/expert_queries` counts the expert calls of the collection episodes
(every live step for oracle gates and label-all, else the steps it acted);
`data/expert_queries` adds the demonstrations' calls and the driver checks
that its own count of calls agrees with the metric.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.envs.rollout import episode_keys
from tubedagger.host.checkpoint import from_bytes, load_progress, save_progress
from tubedagger.host.expert import ExpertFn, normalizer_of
from tubedagger.host.rollout import BatchEnv, Episodes, Rollout, expert_episodes, make_step_functions, run_chunk
from tubedagger.host.spaces import ActionBox, env_sizes, max_episode_steps, reward_threshold
from tubedagger.host.state import EXAMPLE as STATE_FN_EXAMPLE
from tubedagger.host.state import StateFn, StateReader
from tubedagger.loop.buffer import buffer_add, buffer_init
from tubedagger.loop.config import LoopConfig
from tubedagger.loop.gates import Gate, LoopSpec
from tubedagger.loop.metrics import iteration_metrics, run_totals
from tubedagger.loop.novice import Novice, input_scaling
from tubedagger.loop.params import RunParams
from tubedagger.loop.step import reset_seed

ProgressFn = Callable[[int, dict], None]
"""progress_fn(iteration, {name: float}) after each finished iteration."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Demos:
    """Recorded expert trajectories that seed the dataset instead of fresh expert episodes.

    Attributes:
      obs: (N, T, obs_size) observations.
      actions: (N, T, action_size) the expert's actions, in the env's units.
      alive: (N, T) 1 where the step belongs to the episode.
    """

    obs: np.ndarray
    actions: np.ndarray
    alive: np.ndarray


def _first(env):
    """A vector env's first sub-env (whose spec holds the TimeLimit), else the env."""
    envs = getattr(env, "envs", None)
    return envs[0] if envs else env


def _horizon(env, config: LoopConfig) -> int:
    if config.episode_length is not None:
        return config.episode_length
    steps = max_episode_steps(env) or max_episode_steps(_first(env))
    if steps is None:
        raise ValueError("the env has no TimeLimit (spec.max_episode_steps); set LoopConfig.episode_length")
    return steps


def _solved(env, config: LoopConfig) -> float:
    if config.solved_reward is not None:
        return float(config.solved_reward)
    value = reward_threshold(env)
    value = reward_threshold(_first(env)) if value is None else value
    if value is None:
        raise ValueError("the env has no reward_threshold in its spec; set LoopConfig.solved_reward")
    return value


def check_inputs(env, expert: ExpertFn, *, gate: Gate, config: LoopConfig, demos: Demos | None = None,
                 state_fn: StateFn | str | None = None) -> tuple[LoopSpec, ActionBox, Demos | None]:
    """Every refusal of `HostDriver` that needs no compile: (spec, action box, demos as float32), or
    ValueError naming the bad value. Callers that write (a run folder) call it before they write.

    For a gate that reads the state, `state_fn` is called once per sub-env after `reset(seed=0)` to learn
    `spec.state_size`; other gates never call it.
    """
    if (config.action_low, config.action_high) != (-1.0, 1.0):
        raise ValueError(f"LoopConfig.action_low/high = ({config.action_low}, {config.action_high}); the host "
                         "driver scales the env's action box to the loop's units: allowed (-1.0, 1.0)")
    obs_size, box = env_sizes(env)
    spec = LoopSpec(obs_size=obs_size, action_size=box.size, state_size=_state_size(env, gate, state_fn))
    gate.check(spec)
    if demos is not None:
        demos = _checked_demos(demos, spec)
    horizon = _horizon(env, config)
    _solved(env, config)
    demo_rows = demos.obs.shape[0] * demos.obs.shape[1] if demos is not None else config.expert_episodes * horizon
    if not gate.interactive and demo_rows == 0:
        raise ValueError(f"gate {gate.name!r} learns from the demonstrations only, but there are none "
                         f"(expert_episodes = {config.expert_episodes}); allowed: expert_episodes >= 1 or demos")
    if config.obs_normalizer == "expert" and normalizer_of(expert, obs_size) is None:
        raise ValueError("obs_normalizer = 'expert' needs an expert with obs_mean and obs_std attributes; this "
                         "one has none; allowed for it: 'demos' or 'none'")
    return spec, box, demos


def _state_size(env, gate: Gate, state_fn: StateFn | str | None) -> int | None:
    """n of the state function's answers where the gate reads the state, else None (the function unused)."""
    if not gate.needs_state:
        return None
    if state_fn is None:
        raise ValueError("the tube is over the env's physical state (coordinates 'state'), and a Gymnasium env "
                         "exposes none: pass --state-fn MODULE:CALLABLE (HostDriver(state_fn=...)), the function "
                         f"the recordings were made with (host-collect --state-fn), e.g. {STATE_FN_EXAMPLE} for "
                         "MuJoCo envs; or use a tube over observations")
    return StateReader(state_fn).probe(env)


def _checked_demos(demos: Demos, spec: LoopSpec) -> Demos:
    m, a = spec.obs_size, spec.action_size
    obs, actions, alive = (np.asarray(x) for x in (demos.obs, demos.actions, demos.alive))
    if obs.ndim != 3 or obs.shape[-1] != m:
        raise ValueError(f"demos obs has shape {obs.shape}; expected (N, T, {m}) for the env's {m} observations")
    if actions.shape != obs.shape[:2] + (a,):
        raise ValueError(f"demos actions has shape {actions.shape}; expected {obs.shape[:2] + (a,)}")
    if alive.shape != obs.shape[:2]:
        raise ValueError(f"demos alive has shape {alive.shape}; expected {obs.shape[:2]}")
    return Demos(obs=obs.astype(np.float32), actions=actions, alive=alive.astype(np.float32))


class HostDriver:
    """Algorithm 1 with a host-stepped env and a host-side expert (see the module docstring)."""

    def __init__(self, env, expert: ExpertFn, *, gate: Gate, config: LoopConfig = LoopConfig(),
                 demos: Demos | None = None, terminated_is_failure: bool = True,
                 state_fn: StateFn | str | None = None):
        """
        Args:
          env: a `gymnasium.Env` or a `gymnasium.vector` env (any object with their reset/step API and spaces).
          expert: obs (obs_size,) -> action (action_size,) in env units (see `host.expert`).
          gate: the gate (see `loop.algorithms`); its tube, if any, in observation (+ unit action) coordinates
            or over the physical state (then give `state_fn`).
          config: the loop's static settings; episode_length None takes the env's TimeLimit, solved_reward
            None its reward_threshold; action_low/high must stay (-1, 1): the loop's units.
          demos: recorded demonstrations that seed the dataset (no expert calls); None runs
            `config.expert_episodes` expert episodes.
          terminated_is_failure: a `terminated` episode end counts as a failure (MuJoCo tasks terminate on a
            fall); False for envs that terminate on success.
          state_fn: env -> (state_size,) the physical state (`host.state`; a callable or 'module:callable'),
            for a gate that reads it (a tube over the state); called only for such a gate.
        """
        self.spec, self.box, self.demos = check_inputs(env, expert, gate=gate, config=config, demos=demos,
                                                       state_fn=state_fn)
        obs_size = self.spec.obs_size
        self.env = BatchEnv(env)
        self.expert, self.gate, self.config = expert, gate, config
        self.horizon = _horizon(env, config)
        self.solved_reward = _solved(env, config)
        self.query_every_step = bool(gate.interactive and (gate.oracle or config.label_all))
        self.novice = Novice(obs_size=obs_size, action_size=self.box.size, hidden_sizes=config.hidden_sizes,
                             members=gate.members, learning_rate=config.learning_rate)
        demo_rows = (self.demos.obs.shape[0] * self.demos.obs.shape[1] if self.demos is not None
                     else config.expert_episodes * self.horizon)
        label_rows = config.iterations * config.collect_episodes * self.horizon if gate.interactive else 0
        self.capacity = config.buffer_capacity or max(demo_rows + label_rows, 1)
        self.collect = np.arange(config.collect_episodes + config.eval_episodes) < config.collect_episodes
        self.functions = make_step_functions(gate, self.novice, self.spec, self.horizon)
        reader = StateReader(state_fn, size=self.spec.state_size) if gate.needs_state else None
        self.rollout = Rollout(env=self.env, expert=expert, box=self.box, spec=self.spec, horizon=self.horizon,
                               functions=self.functions, query_every_step=self.query_every_step,
                               terminated_is_failure=terminated_is_failure, state=reader)
        self._compile()

    def _compile(self) -> None:
        c, novice, gate, spec = self.config, self.novice, self.gate, self.spec

        def train(state, key, buffer):
            return novice.train(state, key, buffer, steps=c.train_steps, batch_size=c.batch_size)

        def update(params, gate_state, key, buffer, novice_state):
            novice_fn = lambda o: jnp.clip(novice.action(novice_state, o), -1.0, 1.0)  # noqa: E731
            return gate.update(params.gate, gate_state, key, buffer=buffer, novice_fn=novice_fn, spec=spec)

        def metrics(reward, alive, expert_acts, switched, failed, score, labels, nf_obs, nf_score, nf_action):
            return iteration_metrics(reward=reward, alive=alive, expert_acts=expert_acts, switched=switched,
                                     failed=failed, score=score, labels=labels, collect=self.collect,
                                     solved_reward=self.solved_reward, queries_every_step=self.query_every_step,
                                     nonfinite={"obs": nf_obs, "scores": nf_score, "actions": nf_action})

        self._train, self._update, self._metrics = jax.jit(train), jax.jit(update), jax.jit(metrics)
        self._add = jax.jit(buffer_add)

    # -- the pieces of one run -------------------------------------------------------------------------------

    def _seed(self, key: jax.Array) -> tuple[Any, int]:
        """(the dataset before iteration 0, the expert calls it took)."""
        buffer = buffer_init(capacity=self.capacity, obs_size=self.spec.obs_size, action_size=self.spec.action_size)
        if self.demos is not None:
            obs, labels, alive, calls = self.demos.obs, self.box.to_unit(self.demos.actions), self.demos.alive, 0
        elif self.config.expert_episodes > 0:
            keys = jax.random.split(key, self.config.expert_episodes)
            seeds = [int(s) for s in np.asarray(jax.vmap(lambda k: reset_seed(episode_keys(k)[0]))(keys))]
            demos = expert_episodes(self.rollout, seeds)
            obs, labels, alive, calls = demos.obs, demos.expert_action, demos.alive, int(demos.queries.sum())
        else:
            return buffer, 0
        obs, labels = obs.reshape(-1, self.spec.obs_size), labels.reshape(-1, self.spec.action_size)
        mask = (alive.reshape(-1) > 0) & _finite_rows(obs, labels)
        holdout = jax.random.bernoulli(jax.random.fold_in(key, 1), self.gate.holdout_fraction, mask.shape)
        return self._add(buffer, jnp.asarray(np.nan_to_num(obs)), jnp.asarray(np.nan_to_num(labels)),
                         jnp.asarray(mask), holdout), calls

    def _scaling(self, buffer) -> tuple[jax.Array, jax.Array]:
        """(obs_mean, obs_std) (obs_size,) per `config.obs_normalizer`, as the compiled loop's `_input_scaling`."""
        choice = self.config.obs_normalizer
        stats = normalizer_of(self.expert, self.spec.obs_size) if choice == "expert" else None  # checked before
        return input_scaling(choice, buffer.obs, buffer.valid(), stats)

    def _episodes(self, novice_state, gate_state, params, iteration: int, key, done: Episodes | None,
                  save: Callable[[Episodes, int], None]) -> Episodes:
        """All B episodes of an iteration, N at a time; `done` holds the first episodes of a resumed iteration."""
        total = len(self.collect)
        keys = np.asarray(jax.random.split(key, total))
        out = Episodes.empty(total, self.horizon, self.spec.obs_size, self.spec.action_size)
        start = 0
        if done is not None:
            start = done.obs.shape[0]
            out.put(np.arange(start), done)
        big_n = self.env.num_envs
        while start < total:
            # A chunk never mixes collection and evaluation episodes past a partly finished chunk's end.
            stop = min(start + big_n, total)
            index = np.arange(start, stop)
            part = run_chunk(self.rollout, novice_state, gate_state, params, iteration, keys[index],
                             self.collect[index], first_episode=start)
            out.put(index, part)
            start = stop
            save(out.rows(np.arange(start)), start)
        return out

    def _labels(self, out: Episodes) -> np.ndarray:
        labels = (out.alive > 0) & self.collect[:, None]
        if self.gate.interactive:
            labels &= out.expert_acts | self.config.label_all
        else:
            labels &= False
        return labels & _finite_rows(out.obs, out.expert_action)

    # -- a whole run -----------------------------------------------------------------------------------------

    def run(self, seed: int, params: RunParams, *, progress_path: str | Path | None = None, run_id: str = "",
            progress_fn: ProgressFn | None = None) -> dict[str, np.ndarray]:
        """Run Algorithm 1; returns per-iteration metrics (iterations,) and run/* totals, as `make_run`'s run.

        With `progress_path`, progress is saved there (see `host.checkpoint`) and a saved progress of the
        same `run_id` is resumed: finished iterations and episodes are not run again. An `ExpertError`
        (the expert raised) propagates after the last finished chunk of episodes was saved.
        """
        if not isinstance(params, RunParams):
            raise TypeError(f"run takes RunParams(gate=..., loop=...), got {type(params).__name__}")
        params = params.as_arrays()
        key = jax.random.PRNGKey(seed)
        demo_key, novice_key, gate_key, loop_key = jax.random.split(key, 4)
        path = Path(progress_path) if progress_path is not None else None
        saved = load_progress(path, run_id=run_id) if path is not None else None
        if saved is None:
            buffer, demo_calls = self._seed(demo_key)
            obs_mean, obs_std = self._scaling(buffer)
            novice_state = self.novice.init(novice_key, obs_mean=obs_mean, obs_std=obs_std)
            gate_state = self.gate.init(gate_key, spec=self.spec, buffer=buffer, obs_mean=obs_mean, obs_std=obs_std)
            carry = {"novice": novice_state, "gate": gate_state, "buffer": buffer,
                     "demo_calls": jnp.asarray(demo_calls, jnp.int32)}
            done, streak, start, partial, trained = [], 0, 0, None, None
            if path is not None:
                save_progress(path, run_id=run_id, iteration=0, streak=0, carry=carry, metrics=[])
        else:
            carry, done, streak, start, partial, trained = self._restore(saved, novice_key, gate_key)
        keys = jax.random.split(loop_key, self.config.iterations)
        patience = self.config.stop_after_solved
        for i in range(start, self.config.iterations):
            if patience is not None and streak >= patience:
                done.append({**done[-1], "iteration/active": np.asarray(False)})
                continue
            metrics, carry, solved = self._iteration(i, keys[i], params, carry, done, streak, path, run_id,
                                                     partial if i == start else None, trained if i == start else None)
            done.append(metrics)
            streak = streak + 1 if solved else 0
            if path is not None:
                save_progress(path, run_id=run_id, iteration=i + 1, streak=streak, carry=carry, metrics=done)
            if progress_fn is not None:
                progress_fn(i, {k: float(v) for k, v in metrics.items()})
        per_iteration = {k: np.stack([np.asarray(m[k]) for m in done]) for k in done[0]}
        totals = {k: np.asarray(v) for k, v in run_totals({k: jnp.asarray(v) for k, v in per_iteration.items()}).items()}
        return {**per_iteration, **totals}

    def _iteration(self, i, key, params, carry, done, streak, path, run_id, partial, trained):
        k_init, k_train, k_gate, k_roll, k_hold = jax.random.split(key, 5)
        if trained is None:
            novice_state = carry["novice"]
            if not self.config.warm_start:
                novice_state = self.novice.reinit(novice_state, k_init)
            novice_state, loss = self._train(novice_state, k_train, carry["buffer"])
            gate_state = self._update(params, carry["gate"], k_gate, carry["buffer"], novice_state)
            trained = {"novice": novice_state, "gate": gate_state, "loss": loss}

        def save(episodes: Episodes, count: int) -> None:
            if path is not None:
                save_progress(path, run_id=run_id, iteration=i, streak=streak, carry=carry, metrics=done,
                              trained=trained, episodes=episodes.arrays(), episodes_done=count)

        out = self._episodes(trained["novice"], trained["gate"], params, i, k_roll, partial, save)
        labels = self._labels(out)
        holdout = jax.random.bernoulli(k_hold, self.gate.holdout_fraction, labels.shape)
        m, a = self.spec.obs_size, self.spec.action_size
        buffer = self._add(carry["buffer"], jnp.asarray(np.nan_to_num(out.obs).reshape(-1, m)),
                           jnp.asarray(np.nan_to_num(out.expert_action).reshape(-1, a)),
                           jnp.asarray(labels.reshape(-1)), holdout.reshape(-1))
        metrics = self._metrics(out.reward, out.alive, out.expert_acts, out.switched, out.failed, out.score, labels,
                                out.nonfinite_obs, out.nonfinite_score, out.nonfinite_action)
        metrics = {k: np.asarray(v) for k, v in metrics.items()}
        calls = int(out.queries[self.collect].sum())
        if calls != int(metrics["collect/expert_queries"]):
            raise RuntimeError(f"iteration {i}: the expert was called {calls} times in the collection episodes, "
                               f"but collect/expert_queries counts {int(metrics['collect/expert_queries'])}")
        metrics["train/loss"] = np.asarray(jnp.mean(trained["loss"]))
        metrics["data/size"] = np.asarray(buffer.size)
        metrics["data/demo_queries"] = np.asarray(carry["demo_calls"])
        metrics["iteration/active"] = np.asarray(True)
        carry = {"novice": trained["novice"], "gate": trained["gate"], "buffer": buffer,
                 "demo_calls": carry["demo_calls"]}
        return metrics, carry, bool(metrics["eval/solved"])

    def _restore(self, saved: dict, novice_key, gate_key):
        """(carry, finished metrics, streak, next iteration, its finished episodes, its trained states)."""
        buffer = buffer_init(capacity=self.capacity, obs_size=self.spec.obs_size, action_size=self.spec.action_size)
        novice_state = self.novice.init(novice_key)
        gate_state = self.gate.init(gate_key, spec=self.spec, buffer=buffer, obs_mean=novice_state.obs_mean,
                                    obs_std=novice_state.obs_std)
        template = {"novice": novice_state, "gate": gate_state, "buffer": buffer,
                    "demo_calls": jnp.zeros((), jnp.int32)}
        carry = from_bytes(template, saved["carry"])
        meta = saved["meta"]
        partial = trained = None
        if meta["episodes_done"] > 0 and saved["trained"] is not None:
            trained = from_bytes({"novice": novice_state, "gate": gate_state,
                                  "loss": jnp.zeros((self.novice.members,), jnp.float32)}, saved["trained"])
            fields = saved["episodes"]
            partial = Episodes(**{name: fields[name] for name in Episodes.__dataclass_fields__})
        return carry, saved["metrics"], int(meta["streak"]), int(meta["iteration"]), partial, trained


def _finite_rows(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(...,) bool: rows whose observation and action are finite (a NaN row would poison the novice)."""
    return np.all(np.isfinite(obs), axis=-1) & np.all(np.isfinite(actions), axis=-1)
