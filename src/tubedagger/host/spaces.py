"""Gymnasium envs as the host driver sees them: a flat Box observation, a Box action scaled to [-1, 1].

The novice, the gates and the dataset work in the compiled loop's action
units, the box [-1, 1]^a (Brax's convention, `LoopSpec`'s default bounds):
LazyDAgger's τ_sup Σ(high − low)², EnsembleDAgger's τ and the loop's noise
σ mean the same on every env. `ActionBox` maps an env's Box(low, high) to
that box and back, per dimension:

    unit = 2 (a − low) / (high − low) − 1,    a = low + (unit + 1) (high − low) / 2

Discrete action spaces are not supported (the novice is a regression MLP,
and the tube gate's obs+action variant needs a continuous action).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True, kw_only=True)
class ActionBox:
    """A finite per-dimension action box and its affine map to [-1, 1].

    Attributes:
      low, high: (action_size,) float64 bounds of the env's action space, low < high.
    """

    low: np.ndarray
    high: np.ndarray

    @property
    def size(self) -> int:
        return int(self.low.shape[0])

    def __post_init__(self):
        # The affine maps' coefficients, once: these run at every env step.
        object.__setattr__(self, "_half", (self.high - self.low) / 2.0)
        object.__setattr__(self, "_mid", (self.high + self.low) / 2.0)
        # What an expert's answer may be, with float32 round-off allowed
        # (`host.callable_expert.BOUND_TOLERANCE`).
        slack = 1e-6 * (self.high - self.low)
        object.__setattr__(self, "accept_low", self.low - slack)
        object.__setattr__(self, "accept_high", self.high + slack)

    def to_unit(self, action: np.ndarray) -> np.ndarray:
        """Env action (..., action_size) -> the loop's units in [-1, 1] (float32)."""
        return ((np.asarray(action, np.float64) - self._mid) / self._half).astype(np.float32)

    def from_unit(self, unit: np.ndarray) -> np.ndarray:
        """The loop's units (..., action_size) -> env action, clipped to [low, high] (float64)."""
        return self._mid + np.clip(np.asarray(unit, np.float64), -1.0, 1.0) * self._half


def make_gym_env(env_id: str, **kwargs) -> Any:
    """The host commands' env of `env_id`: `gymnasium.make(env_id, **kwargs)`, or for a registered compiled env
    ('nav2d', 'inverted_pendulum', any name of `tubedagger.envs.registry`, also as 'module:name' of a module
    that registers it) the compiled env behind Gymnasium's API (`host.compiled_env`, `make_env(name, **kwargs)`).
    An id that is neither is a ValueError naming it and both kinds."""
    try:
        import gymnasium
    except ModuleNotFoundError:
        raise ValueError(f"env id {env_id!r}: the host commands need Gymnasium, which is not installed; "
                         "pip install -e \".[gym]\"") from None

    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env id {env_id!r}; allowed: a Gymnasium id such as 'InvertedPendulum-v5', or a "
                         "registered compiled env such as 'nav2d'")
    if ":" in env_id:  # 'module:Id': gymnasium imports the module; import it here so that it resolves like
        # an expert's module (working folder on the path) and a failure names it
        from tubedagger.host.user_code import import_user_module

        module = env_id.split(":", 1)[0]
        try:
            import_user_module(module)
        except Exception as error:  # ImportError, or whatever the module raises while importing
            raise ValueError(f"env id {env_id!r}: module {module!r} does not import "
                             f"({type(error).__name__}: {error})") from None
    from tubedagger.host.compiled_env import compiled_host_env, registered_env_name

    name = registered_env_name(env_id)
    if name is not None:
        return compiled_host_env(name, **kwargs)
    try:
        return gymnasium.make(env_id, **kwargs)
    except gymnasium.error.Error as error:  # NameNotFound, VersionNotFound, NamespaceNotFound, ...
        from tubedagger.envs.registry import registered_names

        raise ValueError(f"env id {env_id!r} is neither a Gymnasium id ({error}) nor a registered compiled env; "
                         "allowed: an id registered with gymnasium (see gymnasium.pprint_registry()), or one of "
                         f"the compiled envs {', '.join(registered_names())} (`tubedagger envs`)") from None


def _single_spaces(env) -> tuple[Any, Any]:
    """(observation space, action space) of one env: a vector env's single_* spaces."""
    obs = getattr(env, "single_observation_space", None) or env.observation_space
    act = getattr(env, "single_action_space", None) or env.action_space
    return obs, act


def env_sizes(env) -> tuple[int, ActionBox]:
    """(obs_size, ActionBox) of a gymnasium env or vector env, after checking what the driver supports.

    Raises ValueError for a discrete (or any non-Box) action space, an action
    box with infinite or empty bounds, and an observation space that is not
    a flat (1-d) Box.
    """
    from gymnasium import spaces

    obs_space, act_space = _single_spaces(env)
    if isinstance(act_space, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        raise ValueError(f"action space {act_space} is discrete: not supported (the novice regresses continuous "
                         "actions); allowed: a gymnasium.spaces.Box action space")
    if not isinstance(act_space, spaces.Box) or len(act_space.shape) != 1:
        raise ValueError(f"action space {act_space} is not supported; allowed: a 1-d gymnasium.spaces.Box")
    low, high = np.asarray(act_space.low, np.float64), np.asarray(act_space.high, np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
        raise ValueError(f"action space bounds low={low.tolist()}, high={high.tolist()}; allowed: finite bounds "
                         "with low < high in every dimension (the loop scales actions to [-1, 1])")
    if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"observation space {obs_space} is not supported; allowed: a 1-d gymnasium.spaces.Box "
                         "(wrap the env in gymnasium.wrappers.FlattenObservation)")
    return int(obs_space.shape[0]), ActionBox(low=low, high=high)


def env_id_of(env) -> str:
    """The Gymnasium id the env was made with ('' for an env built by hand)."""
    spec = getattr(env, "spec", None)
    return str(getattr(spec, "id", "") or "")


def max_episode_steps(env) -> int | None:
    """The env's TimeLimit (spec.max_episode_steps), or None."""
    spec = getattr(env, "spec", None)
    steps = getattr(spec, "max_episode_steps", None)
    return int(steps) if steps else None


def reward_threshold(env) -> float | None:
    """The return at which the env counts as solved (spec.reward_threshold), or None."""
    spec = getattr(env, "spec", None)
    value = getattr(spec, "reward_threshold", None)
    return float(value) if value is not None else None
