"""`tubedagger tube ...`: compute, inspect, plot and check reach-tubes."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from tubedagger import progress as progress_ui

TubePath = Annotated[Path, tyro.conf.arg(metavar="TUBE")]


def compute(
    out: Path,
    env: Optional[str] = None,
    expert: Optional[Path] = None,
    system: Optional[Literal["van_der_pol", "nn_pendulum"]] = None,
    gamma: float = 0.2,
    mu: float = 1.1,
    radius: float = 0.1,
    batch_size: int = 512,
    max_samples: int = 16384,
    metric: Literal["pca", "ball", "sensitivity"] = "pca",
    center: Literal["nominal", "mean"] = "nominal",
    bound: Literal["lipschitz", "order"] = "lipschitz",
    horizon: Optional[int] = None,
    with_action: bool = False,
    duration: Optional[float] = None,
    dt: Optional[float] = None,
    seed: int = 0,
    overwrite: bool = False,
) -> None:
    """Compute a stochastic reach-tube (GoTube) and save it as .npz.

    Either --env (a Brax/nav2d env driven by --expert) or --system (a built-in ODE system).

    Args:
        out: Tube file to write (refused if it exists, unless --overwrite).
        env: Environment name; the tube is over its observations.
        expert: Expert checkpoint directory (default: the shipped expert for nav2d and inverted_pendulum).
        system: Built-in continuous-time system instead of an env.
        gamma: Allowed probability of a fresh trajectory outside a slice, in (0, 1).
        mu: Tightness factor > 1 (radius = mu * largest sample distance).
        radius: Radius r0 of the ball of initial states.
        batch_size: Samples per batch (even).
        max_samples: Stop with a warning after this many samples.
        metric: Ellipsoid metric: pca, ball, or sensitivity.
        center: Tube centre: nominal (trajectory from the ball's centre) or mean (of the first batch).
        bound: Coverage bound: lipschitz (GoTube's caps) or order (distribution-free, no derivatives).
        horizon: Steps (env: default its episode length).
        with_action: Tube over observation + expert action (env only).
        duration: Seconds to integrate (ODE systems; default 2 for van_der_pol, 3 for nn_pendulum).
        dt: Seconds between steps (ODE systems; default 0.01 / 0.05).
        seed: Sampling seed.
        overwrite: Replace an existing tube file.
    """
    import jax

    from tubedagger.io_utils import refuse_existing
    from tubedagger.tube import save_tube
    from tubedagger.tube.gotube import GoTubeConfig, compute_tube, tube_metadata

    refuse_existing(out, overwrite=overwrite)
    config = GoTubeConfig(gamma=gamma, mu=mu, radius=radius, batch_size=batch_size, max_samples=max_samples,
                          metric=metric, center=center, bound=bound)
    closed_loop = _closed_loop(env, expert, system, horizon, with_action, duration, dt)
    target = 1 - gamma if bound == "lipschitz" else 1 - config.delta
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with progress_ui.tube_progress(f"tube {closed_loop.name}", config.capacity, target) as report:
            tube, result = compute_tube(closed_loop, config, key=jax.random.PRNGKey(seed), progress_fn=report)
    for warning in caught:
        print(f"warning: {warning.message}")
    save_tube(tube, out, tube_metadata(closed_loop, config, result, seed=seed), overwrite=overwrite,
              extras={"farthest": result.farthest, "coverage": result.coverage})
    print(f"saved {out}: {tube.horizon} steps, dim {tube.dim}, {result.samples} samples, "
          f"coverage {result.min_coverage:.4f} (target {target:.4f}), {result.seconds:.1f} s")


def _closed_loop(env, expert, system, horizon, with_action, duration, dt):
    from tubedagger.tube.systems import ODE_SYSTEMS, expert_closed_loop

    if (env is None) == (system is None):
        raise ValueError(f"give exactly one of --env (got {env!r}) and --system (got {system!r})")
    if system is not None:
        if with_action or expert is not None:
            raise ValueError("--with-action and --expert apply to --env only")
        kwargs = {k: v for k, v in (("duration", duration), ("dt", dt)) if v is not None}
        return ODE_SYSTEMS[system](**kwargs)
    from tubedagger.experts import SHIPPED_EXPERTS, load_expert, shipped_expert_path

    if expert is None:
        if env not in SHIPPED_EXPERTS:
            raise ValueError(f"--expert is required for env {env!r}; shipped experts exist for {list(SHIPPED_EXPERTS)}")
        expert = shipped_expert_path(env)
    loaded = load_expert(expert, env_name=env)
    return expert_closed_loop(loaded, horizon=horizon, with_action=with_action, checkpoint=expert)


def _load(path: Path):
    from tubedagger.tube import load_tube

    return load_tube(path)


def show(path: TubePath, /, steps: int = 6) -> None:
    """Print a tube's summary: horizon, dims, settings, samples, radius and volume over time.

    Args:
        path: Tube file.
        steps: How many evenly spaced steps to list.
    """
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from tubedagger.tube import log_volume

    tube, meta = _load(path)
    console = Console()
    settings = ", ".join(f"{k} {meta[k]:.4g}" if isinstance(meta[k], float) else f"{k} {meta[k]}" for k in ("gamma", "mu", "r0", "metric_type", "bound", "samples",
                                                    "min_coverage", "seed") if k in meta)
    console.print(f"[bold]{path}[/bold]: {meta.get('system', '?')} (env {meta.get('env')}), "
                  f"{meta.get('coordinates', 'state')} coordinates")
    console.print(f"horizon {tube.horizon} steps ({float(tube.t[-1]):.3g} s), dim {tube.dim}, "
                  f"past the horizon: {tube.horizon_rule}")
    console.print(settings)
    logs = np.asarray(log_volume(tube), np.float64)
    table = Table()
    for col in ("step", "t [s]", "radius", "log volume", "(V_t/V_0)^(1/n)"):
        table.add_column(col, justify="right")
    for s in np.unique(np.linspace(0, tube.horizon - 1, max(1, steps)).round().astype(int)):
        table.add_row(str(s), f"{float(tube.t[s]):.3g}", f"{float(tube.radius[s]):.4g}", f"{logs[s]:.4g}",
                      f"{np.exp((logs[s] - logs[0]) / tube.dim):.4g}")
    console.print(table)


def plot(path: TubePath, /, out_dir: Optional[Path] = None, dims: tuple[int, int] = (0, 1),
         betas: tuple[float, ...] = (0.7, 0.2)) -> None:
    """Write PNG figures of a tube: 3-D view over time, volume and dims over time, nav2d top-down.

    Args:
        path: Tube file.
        out_dir: Folder for the figures (default: beside the tube file).
        dims: The two dimensions to draw.
        betas: TubeDAgger boundaries to draw in the nav2d view.
    """
    from tubedagger.tube import load_tube_extras
    from tubedagger.tube.plot import plot_nav2d, plot_tube_3d, plot_volume

    tube, meta = _load(path)
    out_dir = out_dir or path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = path.stem
    written = [plot_tube_3d(tube, out_dir / f"{stem}-3d.png", dims=dims, metadata=meta),
               plot_volume(tube, out_dir / f"{stem}-volume.png", dims=dims, metadata=meta,
                           farthest=load_tube_extras(path).get("farthest"))]
    if meta.get("env") == "nav2d":
        written.append(plot_nav2d(tube, out_dir / f"{stem}-nav2d.png", betas=betas, metadata=meta))
    for figure in written:
        print(f"wrote {figure}")


def certify(imitator: Annotated[Path, tyro.conf.arg(metavar="IMITATOR_TUBE")],
            expert: Annotated[Path, tyro.conf.arg(metavar="EXPERT_TUBE")], /, per_step: bool = False) -> int:
    """Exactly decide, per step, whether the imitator's tube lies inside the expert's; exit 0 only if all do.

    Args:
        imitator: The imitator's tube file.
        expert: The expert's tube file (same horizon and dimension).
        per_step: Print the margin of every step.
    """
    from tubedagger.tube import certify as certify_tubes

    inner, _ = _load(imitator)
    outer, _ = _load(expert)
    report = certify_tubes(inner, outer)
    if per_step:
        for s, (ok, margin) in enumerate(zip(report.contained, report.margin)):
            print(f"step {s}: {'inside' if ok else 'NOT inside'} (margin {margin:+.4g})")
    status = "contained" if report.all_contained else f"NOT contained, first violation at step {report.first_violation}"
    print(f"{report.steps_checked} steps checked: {int(report.contained.sum())} contained; {status}; "
          f"smallest margin {report.margin.min():+.4g} at step {int(report.margin.argmin())}")
    return 0 if report.all_contained else 1


def _parse_boxes(unsafe: str, meta: dict):
    import numpy as np

    if unsafe == "walls":
        if meta.get("env") != "nav2d":
            raise ValueError(f"--unsafe walls means the nav2d walls, but this tube is for env {meta.get('env')!r}")
        from tubedagger.envs.nav2d import Nav2DConfig

        return np.asarray(Nav2DConfig().walls, np.float64)
    if Path(unsafe).is_file():
        return np.asarray(json.loads(Path(unsafe).read_text()), np.float64)
    try:
        return np.asarray([[float(v) for v in row.split(",")] for row in unsafe.split(";") if row.strip()])
    except ValueError as error:
        raise ValueError(f"--unsafe {unsafe!r}: expected 'walls', a JSON file of rows, or rows "
                         "'lo_1,..,lo_k,hi_1,..,hi_k;...'") from error


def check(path: TubePath, /, unsafe: str) -> int:
    """Check every tube slice against unsafe axis-aligned boxes; exit 0 only if none is met.

    Args:
        path: Tube file.
        unsafe: 'walls' (nav2d), a JSON file of box rows, or rows 'lo_1,..,lo_k,hi_1,..,hi_k;...' over the first k dims.
    """
    import numpy as np

    from tubedagger.tube import boxes_intersect

    tube, meta = _load(path)
    boxes = _parse_boxes(unsafe, meta)
    hits = boxes_intersect(tube, boxes)
    steps = np.flatnonzero(hits.any(axis=1))
    if steps.size == 0:
        print(f"{tube.horizon} steps checked against {len(boxes)} boxes: no slice meets an unsafe box")
        return 0
    for b in np.flatnonzero(hits.any(axis=0)):
        met = np.flatnonzero(hits[:, b])
        print(f"box {b} {boxes[b].tolist()}: met at {met.size} steps, first at step {met[0]}")
    print(f"{tube.horizon} steps checked: {steps.size} slices meet unsafe boxes, first at step {steps[0]}")
    return 1


TUBE_COMMANDS = {"compute": compute, "show": show, "plot": plot, "certify": certify, "check": check}
