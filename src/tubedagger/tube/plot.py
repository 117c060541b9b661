"""PNG figures of tubes (matplotlib, headless), as in the paper.

* `plot_tube_3d`: the paper's figure of the first two dimensions over time,
  the slices' projections drawn as rings stacked along the time axis.
* `plot_volume`: the normalised volume over time next to the first two
  dimensions (the tube's projected extent) with the farthest sample of
  each step marked, like GoTube's own plot (paper appendix).
* `plot_top_down`: the tube's slices projected on two dims, filled, with
  optional scaled boundaries s * r_t (`rings`) and a background drawn by
  the caller (the experiments layer draws the nav2d arena and TubeDAgger's
  beta boundaries with it).

All figures are written atomically; the functions return the path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tubedagger.io_utils import atomic_output
from tubedagger.tube.tube import Tube, log_volume


def projected_shapes(tube: Tube, dims: tuple[int, int] = (0, 1)) -> np.ndarray:
    """(T, 2, 2) shape matrices Q of each slice projected onto `dims`.

    The slice {x : |A (x - c)| <= r} projects to {z : (z - c_d)^T Q^{-1} (z - c_d) <= 1}
    with Q the `dims` block of r^2 (A^T A)^{-1}.
    """
    dims = list(dims)
    if len(set(dims)) != 2 or min(dims) < 0 or max(dims) >= tube.dim:
        raise ValueError(f"dims = {tuple(dims)}; expected two distinct indices in [0, {tube.dim})")
    metric = np.asarray(tube.metric, np.float64)
    radius = np.asarray(tube.radius, np.float64)
    shape = np.linalg.inv(np.einsum("tji,tjk->tik", metric, metric)) * radius[:, None, None] ** 2
    return shape[:, dims][:, :, dims]


def rings_of(tube: Tube, dims: tuple[int, int] = (0, 1), *, scale: float = 1.0, points: int = 64) -> np.ndarray:
    """(T, points, 2) boundary of each projected slice, its radius scaled by `scale`."""
    angles = np.linspace(0.0, 2.0 * np.pi, points)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (points, 2)
    factors = np.linalg.cholesky(projected_shapes(tube, dims) + 1e-18 * np.eye(2))
    center = np.asarray(tube.center, np.float64)[:, list(dims)]
    return center[:, None, :] + scale * np.einsum("tij,pj->tpi", factors, circle)


def normalised_volume(tube: Tube) -> np.ndarray:
    """(T,) (V_t / V_0)^(1/n): the volume ratio as a mean radius ratio, finite in any dimension."""
    logs = np.asarray(log_volume(tube), np.float64)
    return np.exp((logs - logs[0]) / tube.dim)


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, plt, path) -> Path:
    path = Path(path)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path


def _labels(metadata: dict | None, dims) -> list[str]:
    names = (metadata or {}).get("dim_names")
    return [names[d] if names else f"dim {d}" for d in dims]


def plot_tube_3d(tube: Tube, path, *, dims=(0, 1), metadata: dict | None = None, max_rings: int = 80) -> Path:
    """The paper's 3-D tube figure: dims[0] and dims[1] against time."""
    plt = _figure()
    every = max(1, tube.horizon // max_rings)
    boundary = rings_of(tube, dims)[::every]
    times = np.asarray(tube.t)[::every]
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for ring, t in zip(boundary, times):
        ax.plot(ring[:, 0], ring[:, 1], zs=t, zdir="z", color="tab:purple", alpha=0.6, lw=0.8)
    center = np.asarray(tube.center)[:, list(dims)]
    ax.plot(center[:, 0], center[:, 1], np.asarray(tube.t), color="black", lw=1.2, label="centre")
    x_label, y_label = _labels(metadata, dims)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_zlabel("time [s]")
    ax.set_title(f"reach-tube of {(metadata or {}).get('system', 'system')}: {tube.horizon} steps")
    ax.legend(loc="upper left")
    return _save(fig, plt, path)


def plot_volume(tube: Tube, path, *, dims=(0, 1), farthest: np.ndarray | None = None,
                metadata: dict | None = None) -> Path:
    """Normalised volume over time, and each of `dims` over time with the tube's extent.

    `farthest` (T, n): the sample farthest from the centre at each step, marked with crosses.
    """
    plt = _figure()
    times = np.asarray(tube.t)
    shapes = projected_shapes(tube, dims)
    center = np.asarray(tube.center)[:, list(dims)]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    axes[0].plot(times, normalised_volume(tube), color="tab:purple")
    axes[0].set_xlabel("time [s]")
    axes[0].set_ylabel(r"normalised volume $(V_t / V_0)^{1/n}$")
    axes[0].set_title("tube volume")
    for ax, k, label in zip(axes[1:], range(2), _labels(metadata, dims)):
        half = np.sqrt(shapes[:, k, k])
        ax.fill_between(times, center[:, k] - half, center[:, k] + half, color="tab:purple", alpha=0.3, label="tube")
        ax.plot(times, center[:, k], color="black", lw=1, label="centre")
        if farthest is not None:
            every = max(1, tube.horizon // 60)
            ax.plot(times[::every], np.asarray(farthest)[::every, dims[k]], "x", color="tab:green", ms=4,
                    label="farthest sample")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.set_title(f"{label} over time")
        ax.legend(loc="best", fontsize=8)
    return _save(fig, plt, path)


def plot_top_down(tube: Tube, path, *, dims=(0, 1), rings: tuple[float, ...] = (),
                  ring_labels: tuple[str, ...] | None = None, background=None, title: str | None = None,
                  metadata: dict | None = None) -> Path:
    """The slices projected on `dims` (filled, purple), their boundaries scaled by each of `rings`, the centre.

    `ring_labels` (one per ring, default "x0.7"...) name the scaled
    boundaries in the legend; `background(ax)` draws under the tube (an
    arena, obstacles).
    """
    plt = _figure()
    fig, ax = plt.subplots(figsize=(9, 5.5))
    if background is not None:
        background(ax)
    labels = ring_labels or tuple(f"{scale:g} r_t" for scale in rings)
    if len(labels) != len(rings):
        raise ValueError(f"ring_labels has {len(labels)} entries for {len(rings)} rings; give one per ring")
    for i, ring in enumerate(rings_of(tube, dims)):
        ax.fill(ring[:, 0], ring[:, 1], color="tab:purple", alpha=0.15, lw=0, zorder=1,
                label="tube" if i == 0 else None)
    colours = ["gold", "tab:green", "tab:orange", "tab:cyan"]
    for k, (scale, label) in enumerate(zip(rings, labels)):
        for i, ring in enumerate(rings_of(tube, dims, scale=scale)):
            ax.plot(ring[:, 0], ring[:, 1], color=colours[k % len(colours)], lw=0.5, alpha=0.6, zorder=3,
                    label=label if i == 0 else None)
    ax.plot(*np.asarray(tube.center)[:, list(dims)].T, color="black", lw=1, zorder=4, label="centre")
    x_label, y_label = _labels(metadata, dims)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_title(title or f"reach-tube of {(metadata or {}).get('system', 'system')} ({tube.horizon} steps), top-down")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, plt, path)
