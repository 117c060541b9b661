"""Environments: the paper's Brax tasks and the nav2d toy, with state get/set and masks; `register_env` adds one."""

from tubedagger.envs.masks import MASK_NAMES, ObservationMask
from tubedagger.envs.nav2d import Nav2D
from tubedagger.envs.nav2d_config import Nav2DConfig
from tubedagger.envs.registry import (
    DEFAULT_BACKEND,
    ENV_NAMES,
    ENV_SPECS,
    EnvSpec,
    env_dt,
    env_spec,
    is_solved,
    make_env,
    register_env,
    registered_names,
)
from tubedagger.envs.rollout import Policy, Trajectory, episode, episode_returns, random_policy, rollout_from
from tubedagger.envs.state import nominal_state, physical_state, reset_to, state_size, state_sizes

__all__ = [
    "DEFAULT_BACKEND", "ENV_NAMES", "ENV_SPECS", "EnvSpec", "MASK_NAMES", "Nav2D", "Nav2DConfig",
    "ObservationMask", "Policy", "Trajectory", "env_dt", "env_spec", "episode", "episode_returns",
    "is_solved", "make_env", "nominal_state", "register_env", "registered_names", "physical_state", "random_policy", "reset_to",
    "rollout_from", "state_size", "state_sizes",
]
