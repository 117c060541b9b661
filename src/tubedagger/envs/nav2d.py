"""The paper's 2-D navigation toy: a point mass flies around walls to a goal.

JAX-native and written against Brax's `Env` API, so PPO, the wrappers and
every rollout utility treat it like any Brax task. It compiles in about a
second and steps at millions of steps per second when vmapped on a CPU,
which makes it the fast environment of the test suite.

Physical state x = (px, py, vx, vy), shape (4,); the observation is x itself.
The action a, shape (2,), is a desired acceleration in [-1, 1]^2, scaled by
`max_accel`. Integration is semi-implicit Euler with linear drag:

    v' = v + dt * (max_accel * clip(a, -1, 1) - drag * v)
    p' = p + dt * v'

The agent starts on the right at `start`, the goal is on the left. Two wall
rectangles block the direct line, so the route is an S: over the first wall,
under the second. Touching a wall or leaving the arena ends the episode as a
crash; entering the goal disc ends it as a success.

Reward per step: `progress_scale` times the decrease of the route potential
(the length of the shortest wall-free path to the goal, through corners kept
`route_margin` away from the walls: a potential without local optima), plus
`goal_bonus` on reaching the goal, minus `crash_penalty` on a crash. These numbers are the fields of
`Nav2DConfig` (`envs.nav2d_config`), which the arena's drawing (`envs.nav2d_plot`) reads too.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from tubedagger.envs.nav2d_config import Nav2DConfig

"""nav2d's observation (= its physical state): position, then velocity."""


def segments_hit_boxes(p: jax.Array, q: jax.Array, boxes: jax.Array) -> jax.Array:
    """Whether segments p->q, shapes (..., 2), cross any box of boxes (B, 4); shape (...).

    Liang-Barsky clipping of each segment against each axis-aligned box.
    """
    p, q = p[..., None, :], q[..., None, :]
    d = q - p
    lo, hi = boxes[:, :2], boxes[:, 2:]
    parallel = jnp.abs(d) < 1e-9
    safe_d = jnp.where(parallel, 1.0, d)
    t0, t1 = (lo - p) / safe_d, (hi - p) / safe_d
    inside_slab = (p >= lo) & (p <= hi)
    t_enter = jnp.where(parallel, jnp.where(inside_slab, -jnp.inf, jnp.inf), jnp.minimum(t0, t1))
    t_exit = jnp.where(parallel, jnp.where(inside_slab, jnp.inf, -jnp.inf), jnp.maximum(t0, t1))
    enter, leave = jnp.max(t_enter, -1), jnp.min(t_exit, -1)
    return jnp.any((enter <= leave) & (leave >= 0.0) & (enter <= 1.0), axis=-1)


def _route_graph(config: "Nav2DConfig") -> tuple[np.ndarray, np.ndarray]:
    """Nodes (K, 2) of the visibility graph and their path distance (K,) to the goal.

    Nodes are the goal and the wall corners pushed `route_margin` outwards
    (those inside the arena and outside every wall); distances come from
    Floyd-Warshall over the edges that cross no wall.
    """
    walls = np.array(config.walls, dtype=np.float32).reshape(-1, 4)
    m = config.route_margin
    corners = [(x, y) for x0, y0, x1, y1 in walls for x in (x0 - m, x1 + m) for y in (y0 - m, y1 + m)]
    ax0, ay0, ax1, ay1 = config.arena
    nodes = np.array(
        [config.goal]
        + [c for c in corners if ax0 < c[0] < ax1 and ay0 < c[1] < ay1 and not np.any(
            (walls[:, 0] <= c[0]) & (c[0] <= walls[:, 2]) & (walls[:, 1] <= c[1]) & (c[1] <= walls[:, 3]))],
        dtype=np.float32,
    )
    blocked = np.asarray(segments_hit_boxes(nodes[:, None, :], nodes[None, :, :], jnp.asarray(walls)))
    dist = np.linalg.norm(nodes[:, None] - nodes[None], axis=-1)
    dist = np.where(blocked, np.inf, dist)
    for k in range(len(nodes)):
        dist = np.minimum(dist, dist[:, k : k + 1] + dist[k : k + 1, :])
    return nodes, dist[:, 0].astype(np.float32)


def route_potential(position: jax.Array, nodes: jax.Array, to_goal: jax.Array, walls: jax.Array) -> jax.Array:
    """Length of the shortest wall-free path from `position` (2,) to the goal, shape ().

    The path runs through the visibility graph (`_route_graph`): the smallest
    |position - node| + to_goal[node] over the nodes in straight sight.
    """
    visible = ~segments_hit_boxes(jnp.broadcast_to(position, nodes.shape), nodes, walls)
    via = jnp.linalg.norm(nodes - position, axis=-1) + to_goal
    return jnp.min(jnp.where(visible, via, jnp.inf))


class Nav2D(Env):
    """Point-mass navigation around two walls (see module docstring)."""

    def __init__(self, config: Nav2DConfig | None = None, **kwargs):
        if kwargs:
            raise ValueError(f"nav2d takes no keyword arguments {sorted(kwargs)}; pass a Nav2DConfig")
        self.config = config or Nav2DConfig()
        c = self.config
        self._walls = jnp.asarray(np.array(c.walls, dtype=np.float32).reshape(-1, 4))
        nodes, to_goal = _route_graph(c)
        self._nodes, self._to_goal = jnp.asarray(nodes), jnp.asarray(to_goal)
        self._nominal = jnp.array([*c.start, 0.0, 0.0], dtype=jnp.float32)

    # --- Brax Env API -----------------------------------------------------
    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "nav2d"

    @property
    def dt(self) -> float:
        return self.config.dt

    def reset(self, rng: jax.Array) -> State:
        noise = jax.random.uniform(rng, (4,), minval=-1.0, maxval=1.0) * self.config.reset_noise
        return self.reset_to(self._nominal + noise)

    # --- the env protocol (tubedagger.envs.protocol) ------------------------
    def state_sizes(self) -> tuple[int, int]:
        return 2, 2

    def physical_parts(self, pipeline_state: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(position, velocity) of the pipeline state (px, py, vx, vy)."""
        return pipeline_state[:2], pipeline_state[2:]

    def nominal_state(self) -> jax.Array:
        """(4,): the start position at rest, the centre of the reset noise."""
        return self._nominal

    def success(self, state: State) -> jax.Array:
        """1.0 once the goal was reached."""
        return state.metrics["reached_goal"]

    def reset_to(self, x: jax.Array, key: jax.Array | None = None) -> State:
        """Start an episode from the physical state x = (px, py, vx, vy); `key` is unused (no noise)."""
        x = jnp.asarray(x, jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        metrics = {"crashed": zero, "reached_goal": zero}
        return State(pipeline_state=x, obs=x, reward=zero, done=zero, metrics=metrics, info={})

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        x = state.pipeline_state
        accel = c.max_accel * jnp.clip(action, -1.0, 1.0) - c.drag * x[2:]
        vel = x[2:] + c.dt * accel
        pos = x[:2] + c.dt * vel
        new_x = jnp.concatenate([pos, vel])
        crashed = self.collides(pos)
        reached = (jnp.linalg.norm(pos - jnp.asarray(c.goal)) < c.goal_radius) & ~crashed
        # Inside a wall no node is in sight (potential inf): a crash earns no progress.
        progress = jnp.where(crashed, 0.0, self.potential(x[:2]) - self.potential(pos))
        reward = c.progress_scale * progress + c.goal_bonus * reached - c.crash_penalty * crashed
        # A finished episode stays finished: later steps give nothing.
        alive = 1.0 - state.done
        done = jnp.maximum(state.done, (crashed | reached).astype(jnp.float32))
        metrics = {
            **state.metrics,  # keep what wrappers record (Brax's EpisodeWrapper adds "reward")
            "crashed": jnp.maximum(state.metrics["crashed"], alive * crashed),
            "reached_goal": jnp.maximum(state.metrics["reached_goal"], alive * reached),
        }
        new_x = jnp.where(alive > 0, new_x, x)
        return state.replace(
            pipeline_state=new_x, obs=new_x, reward=alive * reward, done=done, metrics=metrics
        )

    # --- geometry ---------------------------------------------------------
    def potential(self, position: jax.Array) -> jax.Array:
        """Shortest wall-free path length from `position` (2,) to the goal (reward shaping)."""
        return route_potential(position, self._nodes, self._to_goal, self._walls)

    def collides(self, position: jax.Array) -> jax.Array:
        """Whether a position (2,) touches a wall or lies outside the arena."""
        lo, hi = self._walls[:, :2], self._walls[:, 2:]
        in_wall = jnp.any(jnp.all((position >= lo) & (position <= hi), axis=-1))
        x0, y0, x1, y1 = self.config.arena
        outside = (position[0] < x0) | (position[0] > x1) | (position[1] < y0) | (position[1] > y1)
        return in_wall | outside

    def render(self, trajectories: Sequence[np.ndarray] | np.ndarray, path: str, *, title: str | None = None) -> str:
        """Draw walls, start, goal and trajectories (each (T, >=2) positions) to a PNG at `path`."""
        from tubedagger.envs.nav2d_plot import draw_nav2d

        return draw_nav2d(self.config, trajectories, path, title=title)
