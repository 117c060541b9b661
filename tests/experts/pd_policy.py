"""Policy experts for the tests, as `pd_policy:NAV2D_PD` (an object) and `pd_policy:make_nav2d_pd` (a factory):
a PD law that steers nav2d's point towards its goal (it ignores the walls: an expert, not a good one)."""

import jax.numpy as jnp

from tubedagger.envs.nav2d_config import Nav2DConfig
from tubedagger.experts import PolicyExpert

GOAL = jnp.asarray(Nav2DConfig().goal, jnp.float32)


def pd_to_goal(obs, key):
    """(x, y, vx, vy) -> (ax, ay): 0.8 (goal - position) - 1.2 velocity, clipped to [-1, 1]."""
    return jnp.clip(0.8 * (GOAL - obs[:2]) - 1.2 * obs[2:4], -1.0, 1.0)


NAV2D_PD = PolicyExpert(act=pd_to_goal, env_name="nav2d", obs_size=4, action_size=2, identity="nav2d-pd v1")


def make_nav2d_pd(env):
    """A factory: the same law, its sizes read off the built env."""
    return PolicyExpert(act=pd_to_goal, env_name="nav2d", obs_size=int(env.observation_size),
                        action_size=int(env.action_size), identity="nav2d-pd v1 (factory)")


PENDULUM_SIZED = PolicyExpert(act=lambda obs, key: jnp.zeros(1), env_name="nav2d", obs_size=4, action_size=1,
                              identity="wrong sizes")
"""Names nav2d, but has inverted_pendulum's action size: refused."""

NOT_AN_EXPERT = 42

NOT_FINITE = PolicyExpert(act=lambda obs, key: jnp.full(2, jnp.nan), env_name="nav2d", obs_size=4, action_size=2,
                          identity="nan")
"""Answers NaN: refused at load."""

ENV_UNITS = PolicyExpert(act=lambda obs, key: jnp.array([3.0, 0.0]), env_name="nav2d", obs_size=4, action_size=2,
                         identity="env units")
"""Answers in ±3 instead of [-1, 1]: refused at load, not clipped silently."""

WRONG_SHAPE = PolicyExpert(act=lambda obs, key: jnp.zeros(3), env_name="nav2d", obs_size=4, action_size=2,
                           identity="three actions")
"""Answers three numbers for two actions."""

NOT_JITTABLE = PolicyExpert(act=lambda obs, key: jnp.zeros(2) + float(obs[0]), env_name="nav2d", obs_size=4,
                            action_size=2, identity="host float")
"""Reads a traced value into a Python float: it cannot run under jit."""
