"""The nav2d arena's geometry and dynamics (`Nav2DConfig`), checked when made.

Numbers only (numpy, no jax): the env (`envs.nav2d`) steps with them and the drawing
(`envs.nav2d_plot`) draws them, and neither needs the other for it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

OBS_NAMES = ("x [m]", "y [m]", "vx [m/s]", "vy [m/s]")
"""nav2d's observation entries."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Nav2DConfig:
    """Geometry and dynamics of the navigation task (all lengths in metres)."""

    dt: float = 0.05
    """Integration step in seconds."""
    max_accel: float = 3.0
    """Acceleration for a unit action, m/s^2."""
    drag: float = 0.5
    """Linear drag coefficient, 1/s."""
    arena: tuple[float, float, float, float] = (-5.0, -3.0, 5.0, 3.0)
    """Arena bounds (x_min, y_min, x_max, y_max); leaving them is a crash."""
    walls: tuple[tuple[float, float, float, float], ...] = (
        (1.25, -3.0, 1.75, 0.75),
        (-1.75, -0.75, -1.25, 3.0),
    )
    """Wall rectangles (x_min, y_min, x_max, y_max); touching one is a crash."""
    start: tuple[float, float] = (4.0, 0.0)
    """Nominal start position; the start velocity is zero."""
    reset_noise: float = 0.05
    """Half-width of the uniform noise added to every state entry at reset."""
    goal: tuple[float, float] = (-4.0, 0.0)
    """Goal centre."""
    goal_radius: float = 0.4
    """Goal disc radius; entering it ends the episode as a success."""
    route_margin: float = 0.4
    """Clearance from the wall corners kept by the reward-shaping route."""
    progress_scale: float = 10.0
    """Reward per metre of progress along the route."""
    goal_bonus: float = 100.0
    """Reward for reaching the goal."""
    crash_penalty: float = 50.0
    """Penalty for touching a wall or leaving the arena."""

    def __post_init__(self):
        def bad(name: str, allowed: str) -> ValueError:
            return ValueError(f"Nav2DConfig.{name} = {getattr(self, name)!r}; allowed: {allowed}")

        for name in ("dt", "max_accel", "goal_radius"):
            if not _positive(getattr(self, name)):
                raise bad(name, f"{name} > 0")
        for name in ("drag", "reset_noise", "route_margin", "progress_scale", "goal_bonus", "crash_penalty"):
            if not _positive(getattr(self, name), strict=False):
                raise bad(name, "a finite number >= 0")
        if not _box(self.arena):
            raise bad("arena", "(x_min, y_min, x_max, y_max) with x_min < x_max and y_min < y_max")
        for i, wall in enumerate(self.walls):
            if not _box(wall):
                raise ValueError(f"Nav2DConfig.walls[{i}] = {wall!r}; allowed: (x_min, y_min, x_max, y_max) "
                                 "with x_min < x_max and y_min < y_max")
        for name in ("start", "goal"):
            point = getattr(self, name)
            if not (len(point) == 2 and _inside(point, self.arena) and not any(_inside(point, w) for w in self.walls)):
                raise bad(name, "a point (x, y) inside the arena and outside every wall")


def _positive(value, *, strict: bool = True) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        return False
    return value > 0 if strict else value >= 0


def _box(box) -> bool:
    return len(box) == 4 and all(_positive(abs(v), strict=False) for v in box) and box[0] < box[2] and box[1] < box[3]


def _inside(point, box) -> bool:
    return box[0] <= point[0] <= box[2] and box[1] <= point[1] <= box[3]
