"""Top-down drawing of the nav2d arena (matplotlib, no screen needed)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from tubedagger.io_utils import atomic_output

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


def draw_nav2d(
    config: "Nav2DConfig",
    trajectories: Sequence[np.ndarray] | np.ndarray,
    path: str,
    *,
    title: str | None = None,
) -> str:
    """Save a PNG of the arena with trajectories, each (T, >=2) with x, y first."""
    from tubedagger.plotting import pyplot

    plt = pyplot()
    trajs = [np.asarray(t) for t in trajectories] if not isinstance(trajectories, np.ndarray) else list(trajectories)
    fig, ax = plt.subplots(figsize=(8, 5))
    draw_arena(ax, config)
    for i, traj in enumerate(trajs):
        if traj.ndim != 2 or traj.shape[1] < 2:
            raise ValueError(f"trajectory {i} has shape {traj.shape}; expected (T, >=2) with x, y first")
        ax.plot(traj[:, 0], traj[:, 1], color="tab:blue", alpha=0.6, lw=1, zorder=3)
    ax.set_title(title or f"nav2d: {len(trajs)} trajectories")
    ax.legend(loc="upper left")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path
