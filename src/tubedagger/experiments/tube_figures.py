"""A tube's figures, written beside its file: the paper's 3-D view, the volume plot, and, for an env with a
picture (nav2d), the top-down view with TubeDAgger's β boundaries.

    write_figures(tube, path, metadata, farthest=report.farthest)   # [paths of the PNGs]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def dim_names_nav2d(dim: int) -> list[str]:
    """Axis names of a nav2d tube's coordinates: the observation (x, y, vx, vy), then any action entries."""
    from tubedagger.envs.nav2d import OBS_NAMES

    return list(OBS_NAMES) + [f"action {i}" for i in range(dim - len(OBS_NAMES))]


def gate_rings() -> tuple[float, float]:
    """(β+, β−) of the tube gate's defaults: the TubeDAgger boundaries β r_t the nav2d figure draws (the
    paper's figure drew 0.7 and 0.2; `tube plot --rings 0.7 0.2` draws those)."""
    from tubedagger.loop import get_algorithm

    params = get_algorithm("tube").params()
    return float(params.beta_plus), float(params.beta_minus)


def _image_paths(path: Path, env: str | None) -> dict[str, Path]:
    names = {"3d": path.with_name(f"{path.stem}-3d.png"), "volume": path.with_name(f"{path.stem}-volume.png")}
    if env == "nav2d":
        names["nav2d"] = path.with_name(f"{path.stem}-nav2d.png")
    return names


def write_figures(tube, path, metadata: dict, *, farthest: np.ndarray | None = None, out_dir: Path | None = None,
                  dims: tuple[int, int] = (0, 1), rings: tuple[float, ...] | None = None) -> list[Path]:
    """Write the tube's PNG figures beside `path` (or into `out_dir`); return their paths.

    Every tube: the paper's 3-D view and the volume plot of `tube.plot`.
    nav2d tubes also get the top-down arena view with TubeDAgger's
    boundaries beta * r_t for each beta in `rings` (None: the tube gate's defaults, `gate_rings`).
    """
    from tubedagger.tube.plot import plot_top_down, plot_tube_3d, plot_volume

    path = Path(path)
    target = (Path(out_dir) / path.name) if out_dir is not None else path
    images = _image_paths(target, metadata.get("env"))
    if metadata.get("env") == "nav2d" and not metadata.get("dim_names"):
        metadata = {**metadata, "dim_names": dim_names_nav2d(tube.dim)}
    written = [plot_tube_3d(tube, images["3d"], dims=dims, metadata=metadata),
               plot_volume(tube, images["volume"], dims=dims, metadata=metadata, farthest=farthest)]
    if "nav2d" in images:
        rings = gate_rings() if rings is None else rings
        from tubedagger.envs.nav2d_config import Nav2DConfig
        from tubedagger.envs.nav2d_plot import draw_arena

        written.append(plot_top_down(
            tube, images["nav2d"], rings=tuple(rings), ring_labels=tuple(rf"$\beta = {b:g}$" for b in rings),
            background=lambda ax: draw_arena(ax, Nav2DConfig()), metadata=metadata,
            title=f"nav2d reach-tube ({tube.horizon} steps) and TubeDAgger boundaries"))
    return written
