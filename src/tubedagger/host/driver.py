"""Algorithm 1 on an env the host steps (Gymnasium, a simulator's Python API, a real system).

    driver = HostDriver(env, expert, gate=TubeGate(tube=tube), config=LoopConfig(iterations=10))
    metrics = driver.run(seed=0, params=RunParams(gate=TubeGate.params(beta_minus=0.5, beta_plus=0.8)))

The compiled loop's iteration core (`loop.core`), with the same keys:
seed the dataset with expert demonstrations (or recorded ones), fix the
input scaling, init the novice and the gate; per iteration train the novice
and update the gate, run the collection and evaluation episodes
(`host.rollout`, each step through `IterationCore.policy_step`), add the
labels and compute the metrics; stop once solved `stop_after_solved` times
in a row (the rest of the budget is masked, as in the compiled loop);
`run_totals` at the end. The core's pieces are jitted once each; only the
env and the expert run in Python. On a Brax env behind the Gymnasium API
the two drivers give the same metrics (tests/loop/test_drivers_agree.py).

Actions are in the loop's units [-1, 1] inside (see `host.spaces`): the
expert's answers are scaled in, the executed action is scaled out.

A tube over the physical state needs `state_fn` (`host.state`): the driver
learns the state size from it once (`LoopSpec.state_size`, checked against
the tube) and the rollout passes its answers to the gate.

`collect/expert_queries` counts the expert calls of the collection episodes
(every live step for oracle gates and label-all, else the steps it acted);
`data/demo_queries` counts the demonstrations' calls and the driver checks
that its own count of calls agrees with the metric.

`collect/expert_seconds` (per iteration), `data/demo_seconds`, and the
totals `run/expert_seconds` (demonstrations + every active collection) and
`run/expert_seconds_until_solved` (demonstrations + the collections before
the solving iteration, −1 when not solved) are the expert's wall-clock
seconds (`host.rollout`: inside its calls, or a person's attention measured
by the teleop page's observer).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.envs.rollout import episode_keys
from tubedagger.host.callable_expert import ExpertFn, normalizer_of
from tubedagger.host.progress_file import from_bytes, load_progress, save_progress
from tubedagger.host.rollout import (BatchEnv, Episodes, Rollout, StepObserver, expert_episodes, make_step_functions,
                                     run_chunk)
from tubedagger.host.spaces import ActionBox, env_sizes, max_episode_steps, reward_threshold
from tubedagger.host.state import EXAMPLE as STATE_FN_EXAMPLE
from tubedagger.host.state import StateFn, StateReader
from tubedagger.loop.config import LoopConfig
from tubedagger.loop.core import (IterationCore, IterationKeys, after_iteration, check_dataset, check_demo_shapes,
                                  check_keep_novice, episode_length_of, kept_novice, kept_start, run_keys,
                                  solved_reward_of, stopped)
from tubedagger.loop.gates import Gate, LoopSpec
from tubedagger.loop.metrics import run_totals
from tubedagger.loop.params import RunParams
from tubedagger.loop.step import StepRecord, reset_seed

ProgressFn = Callable[[int, dict], None]
"""progress_fn(iteration, {name: float}) after each finished iteration."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Demos:
    """Recorded expert trajectories that seed the dataset instead of fresh expert episodes.

    Attributes:
      obs: (N, T, obs_size) observations.
      actions: (N, T, action_size) the expert's actions, in the env's units.
      alive: (N, T) 1 where the step belongs to the episode.
      rewards: (N, T) the steps' rewards, or None (the dataset then records NaN).
    """

    obs: np.ndarray
    actions: np.ndarray
    alive: np.ndarray
    rewards: np.ndarray | None = None


def _first(env):
    """A vector env's first sub-env (whose spec holds the TimeLimit), else the env."""
    envs = getattr(env, "envs", None)
    return envs[0] if envs else env


def _horizon(env, config: LoopConfig) -> int:
    return episode_length_of(config, max_episode_steps(env) or max_episode_steps(_first(env)),
                             missing="the env has no TimeLimit (spec.max_episode_steps)")


def _solved(env, config: LoopConfig) -> float:
    value = reward_threshold(env)
    return solved_reward_of(config, reward_threshold(_first(env)) if value is None else value,
                            missing="the env has no reward_threshold in its spec")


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
        check_demo_shapes(demos.obs, demos.actions, demos.alive, spec)
        demos = Demos(obs=np.asarray(demos.obs, np.float32), actions=np.asarray(demos.actions),
                      alive=np.asarray(demos.alive, np.float32),
                      rewards=None if demos.rewards is None else np.asarray(demos.rewards, np.float32))
    check_dataset(gate, config, _demo_rows(demos, config, _horizon(env, config)))
    _solved(env, config)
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


def _demo_rows(demos: Demos | None, config: LoopConfig, horizon: int) -> int:
    return demos.obs.shape[0] * demos.obs.shape[1] if demos is not None else config.expert_episodes * horizon


def _best_init(novice_state, keep_novice: str | None) -> dict:
    """The carry's "best" entry for keep_novice "best" (`loop.core.kept_start`), else nothing."""
    kept = kept_start(novice_state.params, keep_novice)
    return {"best": kept} if kept else {}


def seconds_totals(per_iteration: dict[str, np.ndarray], totals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """run/expert_seconds and run/expert_seconds_until_solved (see the module docstring) from the per-iteration
    metrics (I,) and the run/* totals."""
    active = np.asarray(per_iteration["iteration/active"], bool)
    collect = np.asarray(per_iteration["collect/expert_seconds"], np.float64)
    demos = float(np.asarray(per_iteration["data/demo_seconds"])[0])
    first = int(totals["run/solved_iteration"])
    solved = bool(totals["run/solved"])
    until = demos + float(collect[:first].sum()) if solved else -1.0
    return {"run/expert_seconds": np.asarray(demos + float(collect[active].sum())),
            "run/expert_seconds_until_solved": np.asarray(until)}


class HostDriver:
    """Algorithm 1 with a host-stepped env and a host-side expert (see the module docstring)."""

    def __init__(self, env, expert: ExpertFn, *, gate: Gate, config: LoopConfig = LoopConfig(),
                 demos: Demos | None = None, terminated_is_failure: bool = True,
                 state_fn: StateFn | str | None = None, observer: StepObserver | None = None):
        """
        Args:
          env: a `gymnasium.Env` or a `gymnasium.vector` env (any object with their reset/step API and spaces).
          expert: obs (obs_size,) -> action (action_size,) in env units (see `host.callable_expert`).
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
          observer: watches and paces every episode and phase (`host.rollout.StepObserver`: a person at the
            teleop page); one env only (no vector env). None: nothing is watched, nothing waits.
        """
        self.spec, self.box, self.demos = check_inputs(env, expert, gate=gate, config=config, demos=demos,
                                                       state_fn=state_fn)
        self.env = BatchEnv(env)
        if observer is not None and self.env.num_envs != 1:
            raise ValueError(f"an observer (a person at the teleop page) watches one env; this one runs "
                             f"{self.env.num_envs} (a vector env); allowed: a plain env (--vector-envs 1)")
        self.expert, self.gate, self.config, self.observer = expert, gate, config, observer
        self.horizon = _horizon(env, config)
        self.core = IterationCore.build(gate, config, self.spec, solved_reward=_solved(env, config),
                                        demo_rows=_demo_rows(self.demos, config, self.horizon),
                                        horizon=self.horizon)
        self.functions = make_step_functions(self.core, self.horizon)
        reader = StateReader(state_fn, size=self.spec.state_size) if gate.needs_state else None
        self.rollout = Rollout(env=self.env, expert=expert, box=self.box, spec=self.spec, horizon=self.horizon,
                               functions=self.functions, query_every_step=self.core.queries_every_step,
                               terminated_is_failure=terminated_is_failure, state=reader, observer=observer)
        # The core's pieces, jitted once each; only the env and the expert run in Python.
        self._seed_rows = jax.jit(self.core.seed)
        self._train_and_update = jax.jit(self.core.train_and_update)
        self._add_episodes = jax.jit(self.core.add_episodes)

    # -- the pieces of one run -------------------------------------------------------------------------------

    def _event(self, name: str, **info) -> None:
        if self.observer is not None:
            self.observer.event(name, info)

    def _seed(self, key: jax.Array) -> tuple[Any, int, float]:
        """(the dataset before iteration 0, the expert calls it took, the expert's seconds)."""
        if self.demos is not None:
            d = self.demos
            obs, labels, alive, reward, calls = d.obs, self.box.to_unit(d.actions), d.alive, d.rewards, 0
            seconds = 0.0
        elif self.config.expert_episodes > 0:
            keys = jax.random.split(key, self.config.expert_episodes)
            # The reset key the compiled loop's demonstrations give the env (`envs.rollout.episode`).
            seeds = [int(s) for s in np.asarray(jax.vmap(lambda k: reset_seed(episode_keys(k)[0]))(keys))]
            self._event("demonstrations", episodes=len(seeds))
            demos = expert_episodes(self.rollout, seeds)
            obs, labels, alive, reward = demos.obs, demos.expert_action, demos.alive, demos.reward.astype(np.float32)
            calls = int(demos.queries.sum())
            seconds = float(demos.expert_seconds.sum())
        else:
            return self.core.empty_buffer(), 0, 0.0
        return self._seed_rows(key, obs, labels, alive, reward), calls, seconds

    def _episodes(self, novice_state, gate_state, params, iteration: int, key, done: Episodes | None,
                  save: Callable[[Episodes, int], None]) -> Episodes:
        """All B episodes of an iteration, N at a time; `done` holds the first episodes of a resumed iteration."""
        total = len(self.core.collect)
        keys = np.asarray(jax.random.split(key, total))
        out = Episodes.empty(total, self.horizon, self.spec.obs_size, self.spec.action_size)
        start = 0
        if done is not None:
            start = done.obs.shape[0]
            out.put(np.arange(start), done)
        big_n = self.env.num_envs
        self._event("episodes", iteration=iteration, episodes=total, collect=int(np.sum(self.core.collect)),
                    done=start)
        while start < total:
            # A chunk never mixes collection and evaluation episodes past a partly finished chunk's end.
            stop = min(start + big_n, total)
            index = np.arange(start, stop)
            part = run_chunk(self.rollout, novice_state, gate_state, params, iteration, keys[index],
                             self.core.collect[index], first_episode=start)
            out.put(index, part)
            start = stop
            save(out.rows(np.arange(start)), start)
        return out

    # -- a whole run -----------------------------------------------------------------------------------------

    def run(self, seed: int, params: RunParams, *, progress_path: str | Path | None = None, run_id: str = "",
            progress_fn: ProgressFn | None = None, keep_novice: str | None = None) -> dict[str, np.ndarray]:
        """Run Algorithm 1; returns per-iteration metrics (iterations,) and run/* totals, as `make_run`'s run.

        With `progress_path`, progress is saved there (see `host.progress_file`) and a saved progress of the
        same `run_id` is resumed: finished iterations and episodes are not run again. An `ExpertError`
        (the expert raised) propagates after the last finished chunk of episodes was saved.

        "dataset" is the final aggregated dataset as `make_run`'s (a `loop.buffer.Buffer`, numpy).
        `keep_novice` "final" / "best" adds "novice" as `make_run`'s does: {"params" (a leading (1,) member
        axis), "obs_mean", "obs_std"} of the last active iteration's novice, or of the first iteration with
        the best evaluation reward (kept in the saved progress, so a resumed run keeps the same one).
        """
        if not isinstance(params, RunParams):
            raise TypeError(f"run takes RunParams(gate=..., loop=...), got {type(params).__name__}")
        check_keep_novice(keep_novice)
        params = params.as_arrays()
        demo_key, novice_key, gate_key, keys = run_keys(jax.random.PRNGKey(seed), self.config.iterations)
        path = Path(progress_path) if progress_path is not None else None
        saved = load_progress(path, run_id=run_id) if path is not None else None
        if self.observer is not None:  # what the page shows of the run (nothing is computed without one)
            enter, leave = self.gate.thresholds(params.gate)
            self._event("run", algorithm=self.gate.name, iterations=self.config.iterations, horizon=self.horizon,
                        thresholds={"take_over": float(enter), "hand_back": float(leave)},
                        obs_size=self.spec.obs_size, action_low=self.box.low.tolist(),
                        action_high=self.box.high.tolist(), resumed=saved is not None)
        if saved is None:
            buffer, demo_calls, demo_seconds = self._seed(demo_key)
            stats = normalizer_of(self.expert, self.spec.obs_size) if self.config.obs_normalizer == "expert" else None
            novice_state, gate_state = self.core.init(novice_key, gate_key, buffer, stats)  # stats checked before
            carry = {"novice": novice_state, "gate": gate_state, "buffer": buffer,
                     "demo_calls": jnp.asarray(demo_calls, jnp.int32), "demo_seconds": np.float64(demo_seconds),
                     **_best_init(novice_state, keep_novice)}
            done, streak, start, partial, trained = [], 0, 0, None, None
            if path is not None:
                save_progress(path, run_id=run_id, iteration=0, streak=0, carry=carry, metrics=[])
        else:
            carry, done, streak, start, partial, trained = self._restore(saved, novice_key, gate_key, keep_novice)
        for i in range(start, self.config.iterations):
            if stopped(self.config, streak):
                done.append({**done[-1], "iteration/active": np.asarray(False)})
                continue
            metrics, carry, streak = self._iteration(i, keys[i], params, carry, done, streak, path, run_id,
                                                     partial if i == start else None, trained if i == start else None)
            done.append(metrics)
            if path is not None:
                save_progress(path, run_id=run_id, iteration=i + 1, streak=streak, carry=carry, metrics=done)
            self._event("iteration", iteration=i, metrics={k: float(v) for k, v in metrics.items()})
            if progress_fn is not None:
                progress_fn(i, {k: float(v) for k, v in metrics.items()})
        per_iteration = {k: np.stack([np.asarray(m[k]) for m in done]) for k in done[0]}
        totals = {k: np.asarray(v) for k, v in run_totals({k: jnp.asarray(v) for k, v in per_iteration.items()}).items()}
        out = {**per_iteration, **totals, **seconds_totals(per_iteration, totals),
               "dataset": jax.device_get(carry["buffer"])}
        novice = kept_novice(carry["novice"], carry.get("best", {}), keep_novice)
        return out if novice is None else {**out, "novice": jax.device_get(novice)}

    def _iteration(self, i, key, params, carry, done, streak, path, run_id, partial, trained):
        keys = IterationKeys.of(key)
        self._event("training", iteration=i)
        if trained is None:
            novice_state, gate_state, loss = self._train_and_update(params, carry["novice"], carry["gate"],
                                                                    carry["buffer"], keys)
            trained = {"novice": novice_state, "gate": gate_state, "loss": loss}

        def save(episodes: Episodes, count: int) -> None:
            if path is not None:
                save_progress(path, run_id=run_id, iteration=i, streak=streak, carry=carry, metrics=done,
                              trained=trained, episodes=episodes.arrays(), episodes_done=count)

        out = self._episodes(trained["novice"], trained["gate"], params, i, keys.rollout, partial, save)
        record = StepRecord(**{name: getattr(out, name) for name in StepRecord.__dataclass_fields__})
        gate_state, buffer, metrics = self._add_episodes(params, trained["novice"], trained["gate"], carry["buffer"],
                                                         record, keys, trained["loss"], np.int32(i))
        metrics = {k: np.asarray(v) for k, v in metrics.items()}
        calls = int(out.queries[self.core.collect].sum())
        if calls != int(metrics["collect/expert_queries"]):
            raise RuntimeError(f"iteration {i}: the expert was called {calls} times in the collection episodes, "
                               f"but collect/expert_queries counts {int(metrics['collect/expert_queries'])}")
        metrics["data/demo_queries"] = np.asarray(carry["demo_calls"])
        metrics["data/demo_seconds"] = np.asarray(carry["demo_seconds"], np.float64)
        metrics["collect/expert_seconds"] = np.asarray(out.expert_seconds[self.core.collect].sum(), np.float64)
        metrics["iteration/active"] = np.asarray(True)
        streak, best = after_iteration(streak, carry.get("best", {}), active=True, metrics=metrics,
                                       novice_params=trained["novice"].params)
        carry = {"novice": trained["novice"], "gate": gate_state, "buffer": buffer,
                 "demo_calls": carry["demo_calls"], "demo_seconds": carry["demo_seconds"],
                 **({"best": best} if best else {})}
        return metrics, carry, int(streak)

    def _restore(self, saved: dict, novice_key, gate_key, keep_novice: str | None):
        """(carry, finished metrics, streak, next iteration, its finished episodes, its trained states)."""
        buffer = self.core.empty_buffer()
        novice_state = self.core.novice.init(novice_key)
        gate_state = self.gate.init(gate_key, spec=self.spec, buffer=buffer, obs_mean=novice_state.obs_mean,
                                    obs_std=novice_state.obs_std)
        template = {"novice": novice_state, "gate": gate_state, "buffer": buffer,
                    "demo_calls": jnp.zeros((), jnp.int32), "demo_seconds": np.float64(0.0),
                    **_best_init(novice_state, keep_novice)}
        meta = saved["meta"]
        # Progress saved before the expert's seconds were measured: 0 seconds.
        carry = from_bytes(template, saved["carry"], version=meta["format_version"],
                           defaults={"demo_seconds": np.float64(0.0)})
        partial = trained = None
        if meta["episodes_done"] > 0 and saved["trained"] is not None:
            trained = from_bytes({"novice": novice_state, "gate": gate_state,
                                  "loss": jnp.zeros((self.core.novice.members,), jnp.float32)}, saved["trained"])
            fields = saved["episodes"]
            # Progress saved before episodes kept their executed actions: zeros (only `Gate.observe` reads them).
            # Progress saved before episodes kept their expert seconds: 0 seconds.
            missing = {"expert_seconds": np.zeros(fields["queries"].shape, np.float64)}
            partial = Episodes(**{name: fields[name] if name in fields else missing.get(
                name, np.zeros_like(fields["expert_action"])) for name in Episodes.__dataclass_fields__})
        return carry, saved["metrics"], int(meta["streak"]), int(meta["iteration"]), partial, trained

