"""A tiny Gymnasium env and its expert, for smoke tests and the docs: a damped point mass on a line.

    gymnasium.make("tubedagger.host.toy:PointMass-v0")       # imports this module, which registers it
    expert: tubedagger.host.toy:point_mass_expert           # a PD controller
    state function: tubedagger.host.toy:point_mass_state    # its internal state (x, v), for state tubes

State = observation (x, v), shape (2,); action u in Box(-2, 2, (1,)) (not
[-1, 1], so that the driver's action scaling is exercised). Per step of
dt = 0.1 s: v ← 0.95 v + dt u, x ← x + dt v. Reward 1 − min(x², 1) per step;
the episode terminates (a failure) once |x| > 2 and is truncated after 30
steps. Resets draw x ~ U(−1, 1), v ~ U(−0.2, 0.2). The PD expert u = clip(−4x
− 3v) brings x to 0 within about 15 steps; the spec's reward_threshold (26)
is below its mean return, measured in `tests/host/test_toy.py`.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

DT = 0.1
HORIZON = 30
ENV_ID = "PointMass-v0"


class PointMass(gymnasium.Env):
    """The point mass of the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.state = np.zeros(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = np.array([self.np_random.uniform(-1, 1), self.np_random.uniform(-0.2, 0.2)])
        return self.state.copy(), {}

    def step(self, action):
        u = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -2.0, 2.0))
        x, v = self.state
        v = 0.95 * v + DT * u
        x = x + DT * v
        self.state = np.array([x, v])
        terminated = bool(abs(x) > 2.0)
        return self.state.copy(), float(1.0 - min(x * x, 1.0)), terminated, False, {}


def point_mass_expert(obs: np.ndarray) -> np.ndarray:
    """obs (2,) -> action (1,): the PD law clip(−4x − 3v, −2, 2)."""
    x, v = np.asarray(obs, np.float64)
    return np.array([np.clip(-4.0 * x - 3.0 * v, -2.0, 2.0)])


def point_mass_state(env) -> np.ndarray:
    """env -> (2,) float64 the point mass's internal state (x, v) (`--state-fn`; the same numbers as its
    observation here: the toy observes all of its state)."""
    return np.array(env.unwrapped.state, np.float64)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="tubedagger.host.toy:PointMass", max_episode_steps=HORIZON, reward_threshold=26.0)
