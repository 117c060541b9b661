"""How an env is drawn from above, for the envs that have such a picture: one hook of its `EnvSpec`.

    picture = env_picture("nav2d")        # None for an env without one
    picture.background(ax)                # the arena, onto a matplotlib Axes
    picture.draw_paths(trajectories, "paths.png", title="...")

A tube's top-down figure with TubeDAgger's β boundaries
(`experiments.tube_figures`), `tubedagger play --figure` (every episode's
path) and `play --tube --figure` (who acted where), and `--unsafe NAME` of
`tube certify` read an env's picture and nothing else of it: an env with a
picture of its own sets `EnvSpec.picture` ('module:attr' of an `EnvPicture`,
imported on use) and touches no other file. Envs without one are drawn from
their frames (MuJoCo) or not at all. The teleop page (`host-run ... --expert
browser`) draws the same scene in the browser from its plain data,
`EnvPicture.scene_data()` (`scene`: the arena's bounds, its boxes, circles
and points), the state moving over it.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import numpy as np


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnvPicture:
    """A plane view of an env whose first two observation entries are a position (x, y)."""

    obs_names: tuple[str, ...]
    """Axis names of the observation entries (a tube's figure labels its dims with them)."""
    background: Callable[[Any], None]
    """background(ax): draw the env's fixed scene (walls, start, goal) onto a matplotlib Axes."""
    unsafe_sets: dict[str, Callable[[], np.ndarray]] = dataclasses.field(default_factory=dict)
    """Named unsafe sets: name -> () -> boxes (U, 2k) [lo_1..lo_k, hi_1..hi_k] over the first k entries."""
    scene: Callable[[], dict] | None = None
    """scene() -> the fixed scene as plain data, for pages that draw it themselves (the teleop page):
    {"bounds": [x_min, y_min, x_max, y_max], "boxes": [[x_min, y_min, x_max, y_max], ...] (walls, drawn as
    obstacles), "circles": [{"x", "y", "r", "label"}, ...] (goals), "points": [{"x", "y", "label"}, ...]
    (a start)}, in the units of the first two observation entries; None: the scene is drawn by `background`
    only."""

    def dim_names(self, dim: int) -> list[str]:
        """Axis names of a tube's `dim` coordinates: the observation's, then any action entries."""
        return list(self.obs_names[:dim]) + [f"action {i}" for i in range(dim - len(self.obs_names))]

    def draw_paths(self, trajectories: Sequence[np.ndarray], path, *, title: str) -> str:
        """A PNG at `path` of the scene and each trajectory (T, >= 2: x, y first), written whole."""
        from tubedagger.io_utils import atomic_output
        from tubedagger.plotting import pyplot

        plt = pyplot()
        fig, ax = plt.subplots(figsize=(8, 5))
        self.background(ax)
        for i, traj in enumerate(np.asarray(t) for t in trajectories):
            if traj.ndim != 2 or traj.shape[1] < 2:
                raise ValueError(f"trajectory {i} has shape {traj.shape}; expected (T, >=2) with x, y first")
            ax.plot(traj[:, 0], traj[:, 1], color="tab:blue", alpha=0.6, lw=1, zorder=3)
        ax.set_title(title)
        ax.legend(loc="upper left")
        fig.tight_layout()
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=120, format="png")
        plt.close(fig)
        return str(path)

    def scene_data(self) -> dict | None:
        """`scene()` checked (see `scene`): floats and labels only; ValueError naming the first bad entry."""
        if self.scene is None:
            return None
        data = self.scene()
        known = {"bounds", "boxes", "circles", "points"}
        if not isinstance(data, dict) or not known >= set(data) or "bounds" not in data:
            raise ValueError(f"scene() = {data!r:.80}; allowed: a dict with 'bounds' and any of {sorted(known)}")
        out = {"bounds": _numbers(data["bounds"], 4, "bounds")}
        out["boxes"] = [_numbers(box, 4, f"boxes[{i}]") for i, box in enumerate(data.get("boxes", []))]
        for kind, fields in (("circles", ("x", "y", "r")), ("points", ("x", "y"))):
            out[kind] = []
            for i, item in enumerate(data.get(kind, [])):
                if not (isinstance(item, dict) and set(fields) <= set(item)):
                    raise ValueError(f"scene {kind}[{i}] = {item!r:.60}; allowed: a dict with {', '.join(fields)} "
                                     "and an optional label")
                entry = dict(zip(fields, _numbers([item[f] for f in fields], len(fields), f"{kind}[{i}]")))
                out[kind].append({**entry, "label": str(item.get("label", ""))})
        return out

    def unsafe(self, name: str) -> np.ndarray:
        """The boxes of the named unsafe set; ValueError naming the sets this env has."""
        if name not in self.unsafe_sets:
            raise ValueError(f"unsafe set {name!r}; allowed: {', '.join(self.unsafe_sets) or 'none for this env'}")
        return np.asarray(self.unsafe_sets[name](), np.float64)


def _numbers(values, size: int, where: str) -> list[float]:
    """`size` finite floats, or a ValueError naming `where`."""
    try:
        array = np.asarray(values, np.float64)
    except (TypeError, ValueError):
        array = np.array([np.nan])
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"scene {where} = {values!r:.60}; allowed: {size} finite numbers")
    return array.tolist()
