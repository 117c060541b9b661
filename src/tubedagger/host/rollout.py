"""Episodes of Algorithm 1 on a host-stepped env: the loop's step function, jitted once, around `env.step`.

Per env step, for a batch of N envs (N = 1 for a plain `gymnasium.Env`,
N = num_envs for a `gymnasium.vector` env), one call of the compiled
`step_fn` (a vmap of `loop.core.IterationCore.policy_step`, the function the
compiled loop's scan calls) decides who acts and returns the action; the env
is stepped on the host.

The expert is asked only when the gate needs its answer:

* an oracle gate (`gate.oracle`) or label-all (DAgger) reads π*(s) at every
  step: the expert is asked first, then `step_fn` runs once;
* any other gate's enter score does not read π*(s), so `step_fn` runs with a
  placeholder; only where it says the expert acts is the expert asked and
  `step_fn` run again with its answer (a supervised step's hand-back score,
  LazyDAgger's measured discrepancy, does read it). Rows where the expert
  does not act keep the first result, which did not depend on the placeholder.

Evaluation episodes (the novice alone) never ask the expert.

A gate that reads the env's physical state (`gate.needs_state`: a tube over
the state) gets it from the rollout's state function (`host.state`), called
after the reset and after every step at the live rows of collection episodes:
evaluation episodes keep the mode unchanged and no metric reads their scores,
so their rows carry zeros instead of a host call per step. Other gates never
call it.

Randomness is the compiled loop's (`loop.step.episode_randomness`): each
episode key gives (reset key, gate keys, unit noise); the env's reset seed is
`loop.step.reset_seed` of the reset key. So a vector env and a plain env give
the same episodes, and a Brax env behind this API the compiled loop's
(tests/host/test_drivers_agree.py).

Every episode records the expert's seconds (`Episodes.expert_seconds`): the
wall time inside its calls, or, with a `StepObserver` (a person at the
teleop page, `host.teleop`), the seconds the observer measured: the wall time
of the steps the person acted, take-over to hand-back. The observer also
paces the shown episodes in wall time and may leave a fumbled correction's
labels out (their expert actions become NaN, which no label keeps). Without
an observer nothing else changes: one `perf_counter` per expert call.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.envs.rollout import noisy_expert_action
from tubedagger.host.callable_expert import ExpertFn, ask, ask_flagged
from tubedagger.host.spaces import ActionBox
from tubedagger.host.state import StateReader
from tubedagger.loop.core import IterationCore
from tubedagger.loop.gates import LoopSpec
from tubedagger.loop.step import episode_randomness, episode_start, reset_seed

ROW_FIELDS = ("expert_acts", "switched", "score", "nonfinite_score", "nonfinite_action", "supervised_next")
"""The scalar outputs of one step, packed in front of the action in one float32 row (one device→host copy)."""


@dataclasses.dataclass
class Episodes:
    """What a host rollout keeps of B episodes of at most T steps; numpy, (B, T) unless noted."""

    obs: np.ndarray
    """(B, T, obs_size) float32 s_t."""
    action: np.ndarray
    """(B, T, action_size) float32 the executed action in [-1, 1] units."""
    expert_action: np.ndarray
    """(B, T, action_size) float32 π*(s_t) in [-1, 1] units; NaN where the expert was not asked."""
    reward: np.ndarray
    alive: np.ndarray
    """1.0 while the episode runs (before its first terminated/truncated)."""
    expert_acts: np.ndarray
    switched: np.ndarray
    failed: np.ndarray
    """1.0 at the live step whose `terminated` counts as a failure."""
    score: np.ndarray
    nonfinite_obs: np.ndarray
    nonfinite_score: np.ndarray
    nonfinite_action: np.ndarray
    queries: np.ndarray
    """(B,) int: expert calls per episode."""
    expert_seconds: np.ndarray
    """(B,) float64: the expert's wall-clock seconds per episode (see the module docstring)."""

    @classmethod
    def empty(cls, episodes: int, horizon: int, obs_size: int, action_size: int) -> "Episodes":
        shape = (episodes, horizon)
        zeros = lambda dtype=np.float32: np.zeros(shape, dtype)  # noqa: E731
        return cls(obs=np.zeros(shape + (obs_size,), np.float32), action=np.zeros(shape + (action_size,), np.float32),
                   expert_action=np.full(shape + (action_size,), np.nan, np.float32),
                   reward=zeros(), alive=zeros(), expert_acts=zeros(bool), switched=zeros(bool), failed=zeros(),
                   score=zeros(), nonfinite_obs=zeros(bool), nonfinite_score=zeros(bool),
                   nonfinite_action=zeros(bool), queries=np.zeros(episodes, np.int64),
                   expert_seconds=np.zeros(episodes, np.float64))

    def rows(self, index: np.ndarray) -> "Episodes":
        """The episodes at `index` (a new Episodes)."""
        return Episodes(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})

    def put(self, index: np.ndarray, part: "Episodes") -> None:
        for f in dataclasses.fields(self):
            getattr(self, f.name)[index] = getattr(part, f.name)

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


class BatchEnv:
    """A plain `gymnasium.Env` or a `gymnasium.vector` env behind one batched interface (N rows)."""

    def __init__(self, env):
        self.env = env
        self.vector = hasattr(env, "num_envs")
        self.num_envs = int(env.num_envs) if self.vector else 1

    def reset(self, seeds: list[int]) -> np.ndarray:
        """Reset every row with its seed; obs (N, obs_size)."""
        if self.vector:
            obs, _ = self.env.reset(seed=list(seeds))
            return np.asarray(obs)
        obs, _ = self.env.reset(seed=int(seeds[0]))
        return np.asarray(obs)[None]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """actions (N, action_size) -> obs (N, m), reward (N,), terminated (N,), truncated (N,)."""
        if self.vector:
            obs, reward, terminated, truncated, _ = self.env.step(actions)
            return np.asarray(obs), np.asarray(reward, np.float64), np.asarray(terminated), np.asarray(truncated)
        obs, reward, terminated, truncated, _ = self.env.step(actions[0])
        return (np.asarray(obs)[None], np.array([reward], np.float64), np.array([terminated]),
                np.array([truncated]))


@dataclasses.dataclass
class HostSteps:
    """What `host_unroll` records of a batch of N episodes: (T, N, ...) arrays, the first `steps` in use."""

    obs: np.ndarray
    """(T, N, obs_size) float32 s_t."""
    reward: np.ndarray
    """(T, N) the step's reward, 0 once the episode has ended."""
    alive: np.ndarray
    """(T, N) bool: the episode had not ended before this step."""
    failed: np.ndarray
    """(T, N) 1.0 at the live step whose `terminated` counts as a failure."""
    steps: int

    def batch_first(self, name: str) -> np.ndarray:
        """Field `name` as (N, steps, ...)."""
        return np.swapaxes(getattr(self, name)[:self.steps], 0, 1)


HostAct = Callable[[int, np.ndarray, np.ndarray], np.ndarray]
"""act(t, obs (N, obs_size), alive (N,) bool) -> actions (N, action_size) in the env's units: one step's choice
for every row (a finished row's action is not recorded, but must be valid)."""


@dataclasses.dataclass(frozen=True)
class StepView:
    """One step of a shown episode (row 0 of the batch), as a `StepObserver` sees it before `env.step`."""

    kind: str
    """"demo" (a demonstration: the expert acts throughout), "collect" or "eval" (the novice alone)."""
    episode: int
    """The episode's index among the iteration's (or the demonstrations')."""
    t: int
    obs: np.ndarray
    """(obs_size,) s_t."""
    action: np.ndarray
    """(action_size,) the executed action, in the env's units."""
    expert_acts: bool
    switched: bool
    score: float
    """The gate's enter score (TubeDAgger: the tube ratio); NaN in demonstrations."""


@dataclasses.dataclass(frozen=True)
class EpisodeCost:
    """What a `StepObserver` measured of one finished episode."""

    seconds: float
    """The expert's (the person's) seconds of attention in it."""
    discarded: np.ndarray | None = None
    """(T,) bool steps whose labels are left out (a correction marked fumbled), or None."""


class StepObserver(Protocol):
    """Watches (and paces) the episodes of a host run: the teleop page's side of the loop (`host.teleop`).

    Only for a batch of one env. `step` may sleep (a fixed control rate in wall time) or wait (a paused run);
    it may raise `ExpertError` (the person stopped the run): the run stops as for an expert that raised.
    """

    def event(self, name: str, info: dict) -> None:
        """A phase of the run: "run", "cell", "demonstrations", "training", "episodes", "iteration", "stored"."""

    def step(self, view: StepView) -> None:
        """One step, after the decision, before the env steps."""

    def end_episode(self) -> EpisodeCost:
        """The episode just shown has ended."""


def host_unroll(env: BatchEnv, seeds: list[int], act: HostAct, *, horizon: int, obs_size: int, watch: int,
                terminated_is_failure: bool = True) -> HostSteps:
    """N episodes in lock-step on a host-stepped env: the Python twin of `envs.rollout.unroll`.

    Resets row i with seeds[i] (len N), then per step t: actions = act(t, obs, alive), step, record, alive &=
    ~(terminated | truncated), until the horizon or until the first `watch` rows have all ended (the rest are
    padding). The done rule and what is recorded are written here once, for the gated episodes and the
    expert's demonstrations alike.
    """
    n = env.num_envs
    out = HostSteps(obs=np.zeros((horizon, n, obs_size), np.float32), reward=np.zeros((horizon, n)),
                    alive=np.zeros((horizon, n), bool), failed=np.zeros((horizon, n), np.float32), steps=0)
    obs = env.reset([int(s) for s in seeds])
    alive = np.ones(n, bool)
    for t in range(horizon):
        out.obs[t] = obs
        actions = act(t, obs, alive)
        obs, reward, terminated, truncated = env.step(np.asarray(actions, np.float32))
        terminated = np.asarray(terminated, bool)
        out.alive[t], out.reward[t] = alive, np.where(alive, reward, 0.0)
        out.failed[t] = alive & terminated if terminated_is_failure else 0.0
        alive = alive & ~(terminated | np.asarray(truncated, bool))
        out.steps = t + 1
        if not alive[:watch].any():
            break
    return out


@dataclasses.dataclass
class StepFunctions:
    """The compiled per-step program and a counter of its traces (a retrace is a recompile)."""

    step: Callable
    """step(novice_state, gate_state, params, episode_state, obs (N, m), expert (N, a), take_over (N,), t (N,),
    iteration (), key (N, 2), noise (N, a), gated (N,), state (N, n) = None) -> (episode_state, rows (N, 6 + a): `ROW_FIELDS`,
    then the action). `state` is the physical state for a gate that reads it, else None."""
    keys: Callable
    """keys(episode_keys (N, 2)) -> (reset seeds (N,), gate keys (N, T, 2), unit noise (N, T, a))."""
    start: Callable
    """start(N) -> a batched EpisodeState at episode start."""
    traces: dict


def make_step_functions(core: IterationCore, horizon: int) -> StepFunctions:
    """Jit the loop's step (`IterationCore.policy_step`) for a batch of envs (compiled once per batch size)."""
    traces = {"step": 0, "keys": 0}
    gate, spec = core.gate, core.spec

    def one(novice_state, gate_state, params, episode_state, obs, expert_action, take_over, t, iteration, key,
            noise, gated, state):
        episode_state, decision, action, bad = core.policy_step(
            novice_state, gate_state, params, episode_state, obs=obs, expert_action=expert_action, t=t,
            iteration=iteration, key=key, unit_noise=noise, gated=gated, state=state, expert_take_over=take_over)
        flags = jnp.stack([decision.expert_acts, decision.switched, decision.score, decision.nonfinite_score, bad,
                           episode_state.mode.supervised])
        return episode_state, jnp.concatenate([flags.astype(jnp.float32), action.astype(jnp.float32)])

    def step(novice_state, gate_state, params, episode_state, obs, expert_action, take_over, t, iteration, keys,
             noise, gated, state=None):
        traces["step"] += 1  # runs once per trace
        state = None if state is None else state.astype(jnp.float32)
        return jax.vmap(one, in_axes=(None, None, None, 0, 0, 0, 0, 0, None, 0, 0, 0, 0))(
            novice_state, gate_state, params, episode_state, obs.astype(jnp.float32), expert_action, take_over, t,
            iteration, keys, noise, gated, state)

    def keys(episode_keys):
        traces["keys"] += 1

        def per_episode(k):
            reset_key, gate_keys, unit_noise = episode_randomness(k, horizon, spec.action_size)
            return reset_seed(reset_key), gate_keys, unit_noise

        return jax.vmap(per_episode)(episode_keys)

    def start(n: int):
        one_state = episode_start(gate)
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), one_state)

    return StepFunctions(step=jax.jit(step), keys=jax.jit(keys), start=start, traces=traces)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Rollout:
    """The static pieces of a host rollout."""

    env: BatchEnv
    expert: ExpertFn
    box: ActionBox
    spec: LoopSpec
    horizon: int
    functions: StepFunctions
    query_every_step: bool
    """The gate reads π*(s) at every step (an oracle), or every visited state is labelled (DAgger)."""
    terminated_is_failure: bool = True
    state: StateReader | None = None
    """The physical state's reader for a gate that reads it (`gate.needs_state`; its size known), else None."""
    observer: StepObserver | None = None
    """Watches and paces the episodes (a person at the teleop page; one env only), else None."""


def run_chunk(r: Rollout, novice_state: Any, gate_state: Any, params: Any, iteration: int,
              episode_keys: np.ndarray, gated: np.ndarray, first_episode: int) -> Episodes:
    """Up to N episodes in lock-step on the batch env (fewer rows than N: the extra envs run unrecorded).

    episode_keys (n, 2), gated (n,) bool, n <= N. Raises ExpertError when the expert fails.
    """
    n, big_n = len(episode_keys), r.env.num_envs
    pad = big_n - n
    keys_in = np.concatenate([episode_keys, np.repeat(episode_keys[-1:], pad, 0)]) if pad else episode_keys
    gated_all = np.concatenate([gated, np.zeros(pad, bool)]) if pad else np.asarray(gated, bool)
    keys_in = np.asarray(keys_in)
    seeds, gate_keys, noise = (np.asarray(a) for a in r.functions.keys(keys_in))
    # (T, N, ...) so that step t's rows are one contiguous block: a strided view costs jit a copy per call.
    gate_keys, noise = (np.ascontiguousarray(np.swapaxes(a, 0, 1)) for a in (gate_keys, noise))
    episode_state = r.functions.start(big_n)
    # The physical state of obs, (N, n) float32, for a gate that reads it (else None); rows not read hold zeros.
    physical = np.zeros((big_n, r.spec.state_size), np.float32) if r.state is not None else None
    # Moved to the device once per chunk; the optimiser state stays behind (acting never reads it).
    fixed = jax.device_put((novice_state.replace(opt_state=()), gate_state, params))
    it = np.int32(iteration)
    a, width = r.spec.action_size, len(ROW_FIELDS) + r.spec.action_size
    # Per step only what the next step needs; the episode's records are filled in once, after it.
    expert_t = np.full((r.horizon, big_n, a), np.nan, np.float32)
    rows_t = np.zeros((r.horizon, big_n, width), np.float32)
    queries = np.zeros(big_n, np.int64)
    seconds = np.zeros(big_n, np.float64)
    supervised = np.zeros(big_n, bool)  # the mode at the start of the step, mirrored from the last step's rows

    # Only numpy arrays go into the compiled step: each jnp.asarray outside jit is a dispatch of its own
    # (~100 µs on 2 cores, more than the step program), while jit moves numpy inputs on its fast path.
    def act(t: int, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        nonlocal episode_state, supervised
        _read_states(r, physical, gated_all & alive, t, first_episode)
        obs32 = np.asarray(obs, np.float32)
        expert = np.zeros((big_n, a), np.float32)
        take_over = np.full(big_n, np.nan, np.float32)  # the expert's own flag where it gave one
        asked = np.zeros(big_n, bool)
        # Rows whose answer is needed before the step: every live gated row for an oracle, else the
        # supervised ones (the expert acts there whatever the score says).
        first = np.flatnonzero(gated_all & alive & (True if r.query_every_step else supervised))
        if first.size:
            _ask_rows(r, obs, first, expert, take_over, first_episode, t, seconds)
            asked[first] = True
        rest = (np.full(big_n, t, np.int32), it, gate_keys[t], noise[t], gated_all, physical)
        next_state, rows = r.functions.step(*fixed, episode_state, obs32, expert, take_over, *rest)
        rows = np.asarray(rows)
        need = (rows[:, 0] > 0.5) & alive & gated_all & ~asked
        if need.any():  # a take-over: the expert acts from this step on, and its answer enters the step
            rows_needed = np.flatnonzero(need)
            _ask_rows(r, obs, rows_needed, expert, take_over, first_episode, t, seconds)
            asked[rows_needed] = True
            next_state, rows = r.functions.step(*fixed, episode_state, obs32, expert, take_over, *rest)
            rows = np.asarray(rows)
            if not np.all(rows[need, 0] > 0.5):
                raise RuntimeError("the gate's take-over decision changed with the expert's answer: it reads "
                                   "π*(s) before the expert acts, so it must be marked as an oracle")
        episode_state = next_state
        supervised = rows[:, 5] > 0.5
        expert_t[t][asked] = expert[asked]
        rows_t[t] = rows
        queries[:] += asked
        executed = r.box.from_unit(rows[:, len(ROW_FIELDS):])
        if r.observer is not None:
            r.observer.step(StepView(kind="collect" if gated_all[0] else "eval", episode=first_episode, t=t,
                                     obs=np.asarray(obs[0]), action=executed[0], expert_acts=bool(rows[0, 0] > 0.5),
                                     switched=bool(rows[0, 1] > 0.5), score=float(rows[0, 2])))
        return executed

    steps = host_unroll(r.env, [int(s) for s in seeds], act, horizon=r.horizon, obs_size=r.spec.obs_size, watch=n,
                        terminated_is_failure=r.terminated_is_failure)
    out = Episodes.empty(big_n, r.horizon, r.spec.obs_size, r.spec.action_size)
    out.queries[:] = queries
    out.expert_seconds[:] = seconds
    _fill(out, steps, expert_t, rows_t)
    if r.observer is not None:
        _observed(out, r.observer.end_episode())
    return out.rows(np.arange(n))


def _observed(out: Episodes, cost: EpisodeCost) -> None:
    """An observed episode (row 0 of `out`): the observer's seconds, its discarded labels made NaN."""
    out.expert_seconds[0] = cost.seconds
    if cost.discarded is not None:
        out.expert_action[0, np.asarray(cost.discarded, bool)[:out.expert_action.shape[1]]] = np.nan


def _ask_rows(r: Rollout, obs: np.ndarray, rows: np.ndarray, expert: np.ndarray, take_over: np.ndarray,
              first_episode: int, t: int, seconds: np.ndarray) -> None:
    """Ask the expert at `rows` (indices): its actions into expert (N, a) in [-1, 1] units, its take-over
    flags (1/0, NaN where it gave none) into take_over (N,), the seconds of each call added to seconds (N,)."""
    for i in rows:
        start = time.perf_counter()
        action, flag = ask_flagged(r.expert, obs[i], r.box, where=_where(first_episode + i, t))
        seconds[i] += time.perf_counter() - start
        expert[i] = r.box.to_unit(action)
        take_over[i] = np.nan if flag is None else float(flag)


def _read_states(r: Rollout, physical: np.ndarray | None, rows: np.ndarray, t: int, first_episode: int) -> None:
    """Fill physical (N, n) at the `rows` (N,) bool with the state function's answers for step t (no-op
    without a state reader)."""
    if r.state is None or not rows.any():
        return
    index = np.flatnonzero(rows)
    physical[index] = r.state.read(r.env.env, index, where=lambda i: _where(first_episode + i, t))


def _fill(out: Episodes, steps: HostSteps, expert: np.ndarray, rows: np.ndarray) -> None:
    """Write an episode batch's records into `out` ((N, T, ...)): the env's (`steps`) and the step function's,
    expert (T, N, a) and rows (T, N, width), the first `steps.steps` in use."""
    used = steps.steps
    live = steps.batch_first("alive")
    flags = np.swapaxes(rows[:used], 0, 1) > 0.5
    values = np.swapaxes(rows[:used], 0, 1)
    obs = steps.batch_first("obs")
    out.obs[:, :used] = obs
    out.action[:, :used] = values[..., len(ROW_FIELDS):]
    out.expert_action[:, :used] = np.swapaxes(expert[:used], 0, 1)
    out.reward[:, :used] = steps.batch_first("reward")
    out.alive[:, :used] = live
    out.expert_acts[:, :used] = flags[..., 0] & live
    out.switched[:, :used] = flags[..., 1] & live
    out.score[:, :used] = values[..., 2]
    out.failed[:, :used] = steps.batch_first("failed")
    out.nonfinite_obs[:, :used] = ~np.all(np.isfinite(obs), axis=-1) & live
    out.nonfinite_score[:, :used] = flags[..., 3] & live
    out.nonfinite_action[:, :used] = flags[..., 4] & live


def _where(episode: int, step: int) -> str:
    return f"at episode {episode}, step {step}"


def expert_episodes(r: Rollout, seeds: list[int], *, noise: float = 0.0,
                    rng: np.random.Generator | None = None) -> Episodes:
    """Expert demonstrations (the expert acts at every step), N at a time.

    The expert is asked at every live step: each of these steps is a label
    (`expert_action`, its answer). With `noise` σ > 0 the executed action is
    clip(a* + σ z) in the loop's [-1, 1] units, z ~ N(0, I) from `rng`: the
    noisy expert of the loop's supervised steps. No state is read (`r.state`
    is for the gate); `expert_episodes_with_states` records states too.
    """
    return _expert_episodes(r, seeds, noise=noise, rng=rng, state=None)[0]


def expert_episodes_with_states(r: Rollout, seeds: list[int], state: StateReader, *, noise: float = 0.0,
                                rng: np.random.Generator | None = None) -> tuple[Episodes, np.ndarray]:
    """`expert_episodes` and the physical states (B, T, n) float64 of their live steps (0 after an end),
    read with `state` after the reset and after every step. ValueError for an unusable state."""
    return _expert_episodes(r, seeds, noise=noise, rng=rng, state=state)


def _expert_episodes(r: Rollout, seeds: list[int], *, noise: float, rng: np.random.Generator | None,
                     state: StateReader | None) -> tuple[Episodes, np.ndarray | None]:
    """(episodes, states (B, T, n) or None without `state`): see `expert_episodes`."""
    episodes = Episodes.empty(len(seeds), r.horizon, r.spec.obs_size, r.spec.action_size)
    states = None
    big_n = r.env.num_envs
    for start in range(0, len(seeds), big_n):
        chunk = seeds[start:start + big_n]
        n = len(chunk)
        part = Episodes.empty(big_n, r.horizon, r.spec.obs_size, r.spec.action_size)
        part_states = None

        def act(t: int, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
            nonlocal part_states
            if state is not None:  # the state of obs: after the reset, then after each step, at the live rows
                live = np.flatnonzero(alive[:n])
                read = state.read(r.env.env, live, where=lambda i: f"in demonstration {start + i}, step {t}")
                if part_states is None:
                    part_states = np.zeros((big_n, r.horizon, read.shape[1]))
                part_states[live, t] = read
            actions = np.zeros((big_n, r.box.size))
            for i in range(big_n):
                if alive[i] and i < n:
                    begin = time.perf_counter()
                    answer = ask(r.expert, obs[i], r.box, where=f"in demonstration {start + i}, step {t}")
                    part.expert_seconds[i] += time.perf_counter() - begin
                    part.expert_action[i, t] = r.box.to_unit(answer)
                    actions[i] = answer
                    if noise > 0:
                        z = rng.standard_normal(r.box.size)
                        actions[i] = r.box.from_unit(np.asarray(noisy_expert_action(
                            part.expert_action[i, t], noise * z, low=-1.0, high=1.0)))
                    part.action[i, t] = r.box.to_unit(actions[i])
                    part.queries[i] += 1
                else:  # a finished or padding row: any valid action (its step is not recorded)
                    actions[i] = (r.box.low + r.box.high) / 2
            if r.observer is not None:
                r.observer.step(StepView(kind="demo", episode=start, t=t, obs=np.asarray(obs[0]), action=actions[0],
                                         expert_acts=True, switched=t == 0, score=float("nan")))
            return actions

        steps = host_unroll(r.env, chunk + [chunk[-1]] * (big_n - n), act, horizon=r.horizon,
                            obs_size=r.spec.obs_size, watch=n, terminated_is_failure=r.terminated_is_failure)
        used = steps.steps
        part.obs[:, :used] = steps.batch_first("obs")
        part.alive[:, :used] = steps.batch_first("alive")
        part.reward[:, :used] = steps.batch_first("reward")
        part.expert_acts[:, :used] = steps.batch_first("alive")
        part.failed[:, :used] = steps.batch_first("failed")
        if r.observer is not None:
            _observed(part, r.observer.end_episode())
        episodes.put(np.arange(start, start + n), part.rows(np.arange(n)))
        if part_states is not None:
            states = np.zeros((len(seeds),) + part_states.shape[1:]) if states is None else states
            states[start:start + n] = part_states[:n]
    return episodes, states
