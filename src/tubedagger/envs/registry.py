"""Environment names, their static facts (sizes, dt, solved rewards), and `make_env`.

The sizes and dt of an `EnvSpec` are facts of the env as built by
`make_env(name)` (full observation, the default backend), written down so
that listing them (`tubedagger envs`) builds nothing;
`tests/envs/test_registry.py` checks them against the built envs.
"""

from __future__ import annotations

import dataclasses
import math

from brax import envs as brax_envs
from brax.envs.base import Env
from brax.envs.wrappers.training import EpisodeWrapper

from tubedagger.envs.masks import ObservationMask, validate_mask
from tubedagger.envs.nav2d import Nav2D

DEFAULT_BACKEND = "generalized"
"""Brax backend of the paper's experts."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnvSpec:
    """What the project knows about an environment besides its dynamics."""

    name: str
    solved_reward: float
    """Evaluation return at which a novice counts as having solved the task."""
    solved_source: str
    """Where the solved threshold comes from (a key of `SOLVED_SOURCES`)."""
    episode_length: int
    """Default episode length in steps."""
    obs_size: int
    """Length of the full observation (no mask)."""
    action_size: int
    """Length of the action."""
    state_size: int
    """Length of the physical state (q, qd) that tubes start from."""
    dt: float
    """Control time step in seconds (Brax: sys.opt.timestep * n_frames)."""


SOLVED_SOURCES = {
    "paper": "the paper's appendix table of solved thresholds",
    "expert80": "our choice: 80% of the return of the paper authors' published expert",
    "expert/0.8": "our choice: the paper authors' expert return / 0.8 (the returns are negative)",
    "goal": "our choice: only reachable by reaching the goal (bonus 100 + route progress)",
    "provisional": "our choice, provisional: no paper threshold and no published expert",
}
_PAPER, _ANCHOR, _ANCHOR_NEG = "paper", "expert80", "expert/0.8"

ENV_SPECS: dict[str, EnvSpec] = {
    s.name: s
    for s in [
        EnvSpec(name="nav2d", solved_reward=150.0, episode_length=200, solved_source="goal",
                obs_size=4, action_size=2, state_size=4, dt=0.05),
        EnvSpec(name="inverted_pendulum", solved_reward=1000.0, solved_source=_PAPER, episode_length=1000,
                obs_size=4, action_size=1, state_size=4, dt=0.04),
        EnvSpec(name="inverted_double_pendulum", solved_reward=5000.0, solved_source=_PAPER, episode_length=1000,
                obs_size=8, action_size=1, state_size=6, dt=0.02),
        EnvSpec(name="hopper", solved_reward=2500.0, solved_source=_PAPER, episode_length=1000,
                obs_size=11, action_size=3, state_size=12, dt=0.008),
        EnvSpec(name="halfcheetah", solved_reward=8000.0, solved_source=_PAPER, episode_length=1000,
                obs_size=17, action_size=6, state_size=18, dt=0.05),
        EnvSpec(name="ant", solved_reward=7000.0, solved_source=_PAPER, episode_length=1000,
                obs_size=27, action_size=8, state_size=29, dt=0.05),
        EnvSpec(name="humanoid", solved_reward=7750.0, solved_source=_ANCHOR, episode_length=1000,
                obs_size=244, action_size=17, state_size=47, dt=0.015),
        EnvSpec(name="humanoidstandup", solved_reward=39500.0, solved_source=_ANCHOR, episode_length=1000,
                obs_size=244, action_size=17, state_size=47, dt=0.015),
        EnvSpec(name="pusher", solved_reward=-340.0, solved_source=_ANCHOR_NEG, episode_length=1000,
                obs_size=23, action_size=7, state_size=22, dt=0.05),
        EnvSpec(name="reacher", solved_reward=-11.4, solved_source=_ANCHOR_NEG, episode_length=1000,
                obs_size=11, action_size=2, state_size=8, dt=0.02),
        EnvSpec(name="walker2d", solved_reward=3000.0, episode_length=1000, solved_source="provisional",
                obs_size=17, action_size=6, state_size=18, dt=0.008),
    ]
}
ENV_NAMES: tuple[str, ...] = tuple(ENV_SPECS)


def env_spec(name: str) -> EnvSpec:
    """The spec of `name`; unknown names raise a ValueError listing the valid ones."""
    if name not in ENV_SPECS:
        raise ValueError(f"unknown environment {name!r}; valid names: {', '.join(ENV_NAMES)}")
    return ENV_SPECS[name]


def make_env(
    name: str,
    *,
    backend: str | None = None,
    episode_length: int | None = -1,
    obs_mask: str | None = None,
    **kwargs,
) -> Env:
    """Build an environment with Brax's `Env` API.

    Args:
      name: one of `ENV_NAMES`.
      backend: Brax physics backend; default `generalized` (the paper's
        experts were trained on it). nav2d has its own dynamics and accepts
        only None or "nav2d".
      episode_length: wrap in Brax's `EpisodeWrapper` (no auto-reset) with this
        many steps; -1 takes the env's default (1000 for the Brax tasks as in
        the paper, 200 for nav2d); None returns the bare env, e.g. for
        `brax.training.agents.ppo.train`, which adds its own wrappers.
      obs_mask: observation mask (see `tubedagger.envs.masks`); None keeps
        the full observation.
      kwargs: passed to the environment's constructor.
    """
    spec = env_spec(name)
    if name == "nav2d":
        if backend not in (None, "nav2d"):
            raise ValueError(f"nav2d has its own dynamics; backend must be None or 'nav2d', got {backend!r}")
        env: Env = Nav2D(**kwargs)
    else:
        backend = backend or DEFAULT_BACKEND
        if backend not in ("generalized", "positional", "spring", "mjx"):
            raise ValueError(f"unknown backend {backend!r}; allowed: generalized, positional, spring, mjx")
        env = brax_envs.get_environment(name, backend=backend, **kwargs)
    if obs_mask is not None:
        validate_mask(obs_mask, env)
        env = ObservationMask(env, obs_mask)
    if episode_length == -1:
        episode_length = spec.episode_length
    if episode_length is not None:
        if not (isinstance(episode_length, int) and episode_length > 0):
            raise ValueError(f"episode_length must be a positive int, -1 or None; got {episode_length!r}")
        env = EpisodeWrapper(env, episode_length=episode_length, action_repeat=1)
    return env


BRAX_CLASSES = {
    "inverted_pendulum": ("brax.envs.inverted_pendulum", "InvertedPendulum"),
    "inverted_double_pendulum": ("brax.envs.inverted_double_pendulum", "InvertedDoublePendulum"),
    "hopper": ("brax.envs.hopper", "Hopper"),
    "halfcheetah": ("brax.envs.half_cheetah", "Halfcheetah"),
    "ant": ("brax.envs.ant", "Ant"),
    "humanoid": ("brax.envs.humanoid", "Humanoid"),
    "humanoidstandup": ("brax.envs.humanoidstandup", "HumanoidStandup"),
    "pusher": ("brax.envs.pusher", "Pusher"),
    "reacher": ("brax.envs.reacher", "Reacher"),
    "walker2d": ("brax.envs.walker2d", "Walker2d"),
}
"""Registry name -> (module, class) of the Brax task behind it (public Brax modules)."""


def env_name_of(env: Env) -> str | None:
    """The registry name of an env's innermost class (nav2d or a Brax task), or None if unknown."""
    import importlib

    base = type(env.unwrapped)
    if base is Nav2D:
        return "nav2d"
    for name, (module, cls) in BRAX_CLASSES.items():
        if base.__name__ == cls and base is getattr(importlib.import_module(module), cls, None):
            return name
    return None


def observation_size(env: Env) -> int:
    """Length of an env's observation, from a trace of `env.reset` (shapes only, nothing runs).

    Brax's own `env.observation_size` runs reset eagerly, op by op: for
    inverted_pendulum that is 7-11 s on a CPU, against ~0.4 s for this trace.
    """
    import jax

    return int(jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1])


def env_dt(env: Env) -> float:
    """Control time step of an env in seconds (Brax: sys.opt.timestep * n_frames)."""
    return float(env.unwrapped.dt)


def is_solved(name: str, reward: float) -> bool:
    """Whether an evaluation return reaches the env's solved threshold."""
    return not math.isnan(reward) and reward >= env_spec(name).solved_reward
