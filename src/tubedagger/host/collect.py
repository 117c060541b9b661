"""Record expert rollouts from a Gymnasium env into a recordings file (`tube.recorded` layout).

    rec = collect_recordings(env, expert, episodes=600, seed=0)
    save_recordings(rec, "pendulum-expert.npz")
    tube, meta = recorded_tube(rec)                       # then save_tube(tube, "tube.npz", meta)

The expert acts at every step, deterministically as it answers (no noise),
from the env's own reset distribution: reset seeds are drawn from
`numpy.random.default_rng(seed)`, so the same seed records the same episodes
of a deterministic env and expert. A tube built from the file then speaks of
trajectories from that reset distribution under this expert.

With a state function (`state_fn`, see `host.state`) the recordings also
hold the physical state of every live step (`state`, (N, T, n)), for a tube
over the state:

    rec = collect_recordings(env, expert, episodes=600, state_fn="tubedagger.host.experts:mujoco_state")
"""

from __future__ import annotations

import numpy as np

from tubedagger.host.callable_expert import ExpertFn
from tubedagger.host.rollout import BatchEnv, Rollout, expert_episodes, expert_episodes_with_states
from tubedagger.host.spaces import env_id_of, env_sizes, max_episode_steps
from tubedagger.host.state import StateFn, StateReader
from tubedagger.loop.gates import LoopSpec
from tubedagger.tube.recorded import Recordings, make_recordings


def collect_recordings(env, expert: ExpertFn, *, episodes: int, seed: int = 0, horizon: int | None = None,
                       action_noise: float = 0.0, progress_fn=None,
                       state_fn: StateFn | str | None = None) -> Recordings:
    """Record `episodes` expert episodes of at most `horizon` steps (None: the env's TimeLimit).

    `action_noise` σ >= 0 executes clip(a* + σ z) in the loop's [-1, 1] action units (z ~ N(0, I), drawn
    from the seed): the noisy expert of the loop's supervised steps, whose states a TubeDAgger tube must
    hold; the recorded action is the expert's answer a*.

    `state_fn` (a callable env -> (n,) or its 'module:callable'): also record the physical state of every
    live step, called once per sub-env after each reset and step.

    Returns Recordings with obs (N, T, m), alive (N, T), actions (N, T, a) in env units (0 after an
    episode's end), the action bounds, rewards (N, T) and, with `state_fn`, state (N, T, n) float64 (0 after an
    end). Raises ExpertError when the expert fails, ValueError when the state function gives an unusable state.
    """
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes = {episodes!r}; allowed: an int >= 1")
    if isinstance(seed, bool) or not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"seed = {seed!r}; allowed: an int >= 0")
    if not (np.isfinite(action_noise) and action_noise >= 0):
        raise ValueError(f"action_noise = {action_noise!r}; allowed: a finite number >= 0")
    if horizon is not None and not (isinstance(horizon, (int, np.integer)) and horizon >= 1):
        raise ValueError(f"horizon = {horizon!r}; allowed: an integer >= 1, or none (the env's TimeLimit)")
    obs_size, box = env_sizes(env)
    steps = horizon if horizon is not None else max_episode_steps(env)
    if steps is None:
        raise ValueError("the env has no TimeLimit (spec.max_episode_steps); give a horizon")
    batch = BatchEnv(env)
    rollout = Rollout(env=batch, expert=expert, box=box, spec=LoopSpec(obs_size=obs_size, action_size=box.size),
                      horizon=int(steps), functions=None, query_every_step=True)
    rng = np.random.default_rng(seed)
    seeds = [int(s) for s in rng.integers(0, 2 ** 31 - 1, episodes)]
    reader = StateReader(state_fn) if state_fn is not None else None
    parts, states = [], []
    chunk = max(batch.num_envs, 1) * max(1, 64 // max(batch.num_envs, 1))
    for start in range(0, episodes, chunk):
        if reader is None:
            parts.append(expert_episodes(rollout, seeds[start:start + chunk], noise=action_noise, rng=rng))
        else:
            part, state = expert_episodes_with_states(rollout, seeds[start:start + chunk], reader,
                                                      noise=action_noise, rng=rng)
            parts.append(part)
            states.append(state)
        if progress_fn is not None:
            progress_fn(min(start + chunk, episodes), episodes)
    obs = np.concatenate([p.obs for p in parts])
    alive = np.concatenate([p.alive for p in parts])
    unit = np.concatenate([p.expert_action for p in parts])
    actions = np.where(alive[..., None] > 0, box.from_unit(np.nan_to_num(unit)), 0.0)
    rewards = np.concatenate([p.reward for p in parts])
    dt = getattr(getattr(env, "unwrapped", env), "dt", None)
    meta = {"env": env_id_of(env) or None, "source": "tubedagger host-collect", "seed": seed,
            "action_noise": action_noise,
            "dt": float(dt) if isinstance(dt, (int, float)) else None}
    if reader is not None:  # which function read the states: a run over a tube of them needs the same one
        meta.update(state_fn=reader.name, state_size=reader.size)
    return make_recordings(obs=obs, alive=alive, actions=actions, action_low=box.low, action_high=box.high,
                           rewards=rewards, state=np.concatenate(states) if states else None, metadata=meta)
