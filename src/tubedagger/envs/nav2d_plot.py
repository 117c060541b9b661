"""Top-down drawing of the nav2d arena (matplotlib, no screen needed): nav2d's `EnvPicture`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from tubedagger.envs.picture import EnvPicture

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from tubedagger.envs.nav2d_config import Nav2DConfig


def draw_arena(ax: "Axes", config: "Nav2DConfig") -> None:
    """Draw the arena outline, grey walls, start and goal onto `ax`."""
    from matplotlib.patches import Circle, Rectangle

    x0, y0, x1, y1 = config.arena
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="black", lw=1.5))
    for wx0, wy0, wx1, wy1 in config.walls:
        ax.add_patch(Rectangle((wx0, wy0), wx1 - wx0, wy1 - wy0, color="0.55", zorder=2))
    ax.add_patch(Circle(config.goal, config.goal_radius, color="tab:green", alpha=0.5, zorder=2, label="goal"))
    ax.plot(*config.start, marker="o", color="tab:red", ms=8, zorder=4, ls="none", label="start")
    ax.set_xlim(x0 - 0.2, x1 + 0.2)
    ax.set_ylim(y0 - 0.2, y1 + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_nav2d(config: "Nav2DConfig", trajectories: Sequence[np.ndarray] | np.ndarray, path: str, *,
               title: str | None = None) -> str:
    """Save a PNG of the arena with trajectories, each (T, >=2) with x, y first."""
    trajs = [np.asarray(t) for t in trajectories]
    return picture(config).draw_paths(trajs, path, title=title or f"nav2d: {len(trajs)} trajectories")


def arena_scene(config: "Nav2DConfig") -> dict:
    """The arena as plain data (`EnvPicture.scene`): what `draw_arena` draws, for the teleop page."""
    return {"bounds": list(config.arena), "boxes": [list(wall) for wall in config.walls],
            "circles": [{"x": config.goal[0], "y": config.goal[1], "r": config.goal_radius, "label": "goal"}],
            "points": [{"x": config.start[0], "y": config.start[1], "label": "start"}]}


def picture(config: "Nav2DConfig | None" = None) -> EnvPicture:
    """nav2d's picture (`envs.picture`): its arena, its observation names, its walls as the unsafe set."""
    from tubedagger.envs.nav2d_config import OBS_NAMES, Nav2DConfig

    config = config or Nav2DConfig()
    return EnvPicture(obs_names=OBS_NAMES, background=lambda ax: draw_arena(ax, config),
                      unsafe_sets={"walls": lambda: np.asarray(config.walls, np.float64)},
                      scene=lambda: arena_scene(config))
