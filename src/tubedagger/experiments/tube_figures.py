"""A tube's figures, written beside its file: the paper's 3-D view, the volume plot, and, for an env with a
picture (`envs.picture`: nav2d), the top-down view with TubeDAgger's β boundaries.

    write_figures(tube, path, metadata, farthest=report.farthest)   # [paths of the PNGs]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def gate_rings() -> tuple[float, float]:
    """(β+, β−) of the tube gate's defaults: the TubeDAgger boundaries β r_t the nav2d figure draws (the
    paper's figure drew 0.7 and 0.2; `tube plot --rings 0.7 0.2` draws those)."""
    from tubedagger.loop import get_algorithm

    params = get_algorithm("tube").params()
    return float(params.beta_plus), float(params.beta_minus)


def write_figures(tube, path, metadata: dict, *, farthest: np.ndarray | None = None, out_dir: Path | None = None,
                  dims: tuple[int, int] = (0, 1), rings: tuple[float, ...] | None = None) -> list[Path]:
    """Write the tube's PNG figures beside `path` (or into `out_dir`); return their paths.

    Every tube: the paper's 3-D view and the volume plot of `tube.plot`. A tube of an env with a picture
    (`envs.picture`: nav2d) also gets the top-down view of its scene, `<stem>-<env>.png`, with TubeDAgger's
    boundaries beta * r_t for each beta in `rings` (None: the tube gate's defaults, `gate_rings`). The axes
    carry the coordinates' physical names where the env names them (`envs.names.coordinate_names`).
    """
    from tubedagger.envs.registry import env_picture
    from tubedagger.tube.plot import plot_top_down, plot_tube_3d, plot_volume

    path = Path(path)
    target = (Path(out_dir) / path.name) if out_dir is not None else path
    env = metadata.get("env")
    picture = env_picture(env)
    if not metadata.get("dim_names"):
        from tubedagger.envs.names import coordinate_names
        from tubedagger.tube.tube import SPACE_OF

        names = coordinate_names(env, SPACE_OF.get(tube.coordinates, "obs"), tube.dim)
        if names is not None:
            metadata = {**metadata, "dim_names": names}
    written = [plot_tube_3d(tube, target.with_name(f"{target.stem}-3d.png"), dims=dims, metadata=metadata),
               plot_volume(tube, target.with_name(f"{target.stem}-volume.png"), dims=dims, metadata=metadata,
                           farthest=farthest)]
    if picture is not None:
        rings = gate_rings() if rings is None else rings
        written.append(plot_top_down(
            tube, target.with_name(f"{target.stem}-{env}.png"), rings=tuple(rings),
            ring_labels=tuple(rf"$\beta = {b:g}$" for b in rings), background=picture.background,
            metadata=metadata, title=f"{env} reach-tube ({tube.horizon} steps) and TubeDAgger boundaries"))
    return written
