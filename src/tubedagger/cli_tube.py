"""`tubedagger tube ...`: compute, inspect, diagnose, plot and check reach-tubes.

`compute` and `diagnose` take their settings straight from the config
dataclasses (`tube.config.GoTubeConfig`, importable without jax, `experiments.tube_diagnosis.DiagnoseSettings`):
every field is an option, with its default and docstring, and the
dataclass validates the values (a ValueError: exit 2 with one line).
Env tubes go through `experiments.expert_tube`, the one path from an
expert checkpoint to a tube (shared with sweeps).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import tyro

from tubedagger import progress as progress_ui
from tubedagger.cli_common import collected_warnings, defaulting, console, expert_path, print_table, print_warnings
from tubedagger.experiments.tube_diagnosis import DiagnoseSettings
from tubedagger.tube.config import GoTubeConfig

TubePath = Annotated[Path, tyro.conf.arg(metavar="TUBE")]
Int = Annotated[Optional[int], tyro.conf.arg(metavar="INT")]
Seconds = Annotated[Optional[float], tyro.conf.arg(metavar="SECONDS")]
Settings = Annotated[GoTubeConfig, tyro.conf.arg(name="")]
"""The GoTubeConfig fields as top-level options (--gamma, --bound, --initial-set, ...)."""


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuse a bad output location before any work: a folder, an existing file without --overwrite, a
    missing parent folder (a typo builds no tree) or one that is not writable."""
    from tubedagger.io_utils import check_output

    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; give a file path ending in .npz")
    check_output(out, kind="file", overwrite=overwrite, what="--out")


def compute(
    out: Annotated[Path, tyro.conf.arg(metavar="TUBE.npz")],
    settings: Settings = GoTubeConfig(),
    env: Annotated[Optional[str], tyro.conf.arg(metavar="ENV")] = None,
    expert: defaulting("NAME|PATH|MODULE:ATTR", "the shipped expert of --env: nav2d and inverted_pendulum have one",
                       str) = None,
    system: Annotated[Optional[str], tyro.conf.arg(metavar="SYSTEM")] = None,
    horizon: Int = None,
    with_action: bool = False,
    space: Annotated[Optional[str], tyro.conf.arg(metavar="{obs,obs+action,state}")] = None,
    action_noise: Annotated[Optional[float], tyro.conf.arg(metavar="SIGMA")] = None,
    duration: Seconds = None,
    dt: Seconds = None,
    seed: int = 0,
    overwrite: bool = False,
    allow_unconverged: bool = False,
    construction: Annotated[Optional[str], tyro.conf.arg(metavar="auto")] = None,
) -> int:
    """Compute a stochastic reach-tube and save it as .npz; exit 1 (nothing saved) if it does not converge.

    Either --env (a Brax/nav2d env driven by --expert) or --system (a built-in ODE system).
    The default is a whole-trajectory (joint) tube under the distribution-free order bound, its radius the
    order statistic the claim needs, from the env's reset distribution of the expert whose executed actions
    carry the loop's noise (envs: the construction BENCHMARKS-HISTORY.md measured best) or the sphere (ODE systems).

    Args:
        out: Tube file to write (refused if it exists, unless --overwrite).
        settings: GoTube settings.
        env: Environment name; the tube is over its observations.
        expert: Expert checkpoint, or a shipped expert's name.
        system: Built-in continuous-time system instead of an env: van_der_pol or nn_pendulum.
        horizon: Steps (env: default its episode length).
        with_action: Tube over observation + expert action (env only; the same as --space obs+action).
        space: What the env tube is over: obs (default), obs+action, or state (the env's physical state
            (q, qd), root position included; a sweep's tube gate then compares the loop's env state).
        action_noise: sigma of N(0, sigma^2) noise on the expert's executed actions, clipped (env only, reset
            starts): the tube of the noisy expert that the loop's supervisor mode runs. Default: the loop's
            sigma (0.1) for reset starts, 0 for sphere or ball starts; 0: the deterministic expert (the paper's).
        duration: Seconds to integrate (ODE systems; default 2 for van_der_pol, 3 for nn_pendulum).
        dt: Seconds between steps (ODE systems; default 0.01 / 0.05).
        seed: Sampling seed.
        overwrite: Replace an existing tube file.
        allow_unconverged: Save a tube whose bound did not reach its target (its file says so).
        construction: auto: one rule picks the space, the radius and the gate's thresholds from the expert
            and a BC novice (`experiments.auto_tube`; env only, every candidate from one set of rollouts). It
            prints every candidate's diagnostics; use the tube with (beta_minus, beta_plus) = (0.5, 1).
    """
    import jax

    from tubedagger.programs.cache import program_store
    from tubedagger.tube import save_tube
    from tubedagger.tube.gotube import compute_tube, measure_words, tube_metadata

    _check_out(out, overwrite)
    if (env is None) == (system is None):
        raise ValueError(f"give exactly one of --env (got {env!r}) and --system (got {system!r})")
    if construction is not None:
        return _compute_auto(out, settings, env, expert, construction, horizon=horizon, space=space,
                             with_action=with_action, action_noise=action_noise, seed=seed, overwrite=overwrite)
    with collected_warnings() as caught:
        if system is not None:
            if space is not None or action_noise is not None:
                raise ValueError("--space and --action-noise apply to --env only (an ODE tube is over its state)")
            closed_loop = _ode_system(system, duration, dt, with_action, expert, horizon)
            settings.initial_set_for(closed_loop)  # a bad initial set or bound: fail before the bar starts
            with progress_ui.tube_progress(f"tube {closed_loop.name}", settings.capacity, settings.target,
                                            measure_words(settings.bound, settings.gamma)) as bar:
                tube, result = compute_tube(closed_loop, settings, key=jax.random.PRNGKey(seed), progress_fn=bar,
                                            store=program_store())
            metadata = tube_metadata(closed_loop, settings, result, seed=seed)
        else:
            from tubedagger.experiments.expert_tube import build_tube, resolve_expert

            if duration is not None or dt is not None:
                raise ValueError("--duration and --dt apply to --system only (an env has its own dt)")
            resolved = resolve_expert(env, None if expert is None else expert_path(expert))
            if action_noise is None:
                from tubedagger.experiments.config import TubeSettings
                from tubedagger.loop import LoopParams

                action_noise = TubeSettings(initial_set=settings.initial_set).noise_for(LoopParams().sigma)
            with progress_ui.tube_progress(f"tube {env}", settings.capacity, settings.target,
                                            measure_words(settings.bound, settings.gamma)) as bar:
                tube, result, metadata = build_tube(resolved, settings, with_action=with_action, horizon=horizon,
                                                    seed=seed, progress_fn=bar, action_noise=action_noise,
                                                    space=space)
    print_warnings(caught)
    if not result.converged and not allow_unconverged:
        from tubedagger.experiments.expert_tube import not_converged_message

        print(f"tubedagger: error: {not_converged_message(metadata)}; nothing saved", file=sys.stderr)
        return 1
    save_tube(tube, out, metadata, overwrite=overwrite,
              extras={"farthest": result.farthest, "coverage": result.coverage, "scale": result.scale,
                      "per_step_radius": result.per_step_radius})
    from tubedagger.tube.gotube import bound_words

    print(f"saved {out}: {tube.horizon} steps, dim {tube.dim}, {result.samples} samples, "
          f"{bound_words(result.bound, result.min_coverage, result.target, result.gamma)}, {result.seconds:.1f} s")
    print(f"claim: {result.claim()}")
    return 0


def _compute_auto(out: Path, settings, env, expert, construction: str, *, horizon, space, with_action, action_noise,
                  seed: int, overwrite: bool) -> int:
    """`tube compute --construction auto`: the rule's tube, saved, and every candidate's diagnostics printed."""
    from tubedagger.experiments.auto_tube import AUTO, choice_words, choose_tube
    from tubedagger.experiments.expert_tube import episode_horizon, resolve_expert
    from tubedagger.loop import LoopParams
    from tubedagger.tube import save_tube

    if construction != AUTO:
        raise ValueError(f"--construction {construction!r}; allowed: auto (or leave it out)")
    if env is None:
        raise ValueError("--construction auto needs --env (it scores novices of the env's expert)")
    if space is not None or with_action:
        raise ValueError("--construction auto chooses the tube's space itself; leave --space and --with-action out")
    resolved = resolve_expert(env, None if expert is None else expert_path(expert))
    sigma = LoopParams().sigma if action_noise is None else action_noise
    with collected_warnings() as caught:
        choice = choose_tube(resolved, horizon=episode_horizon(resolved, horizon), sigma=sigma, base=settings,
                             seed=seed, progress_fn=lambda what: print(f"auto: {what}", flush=True))
    print_warnings(caught)
    save_tube(choice.tube, out, choice.metadata, overwrite=overwrite, extras=choice.extras)
    print(choice_words(choice.metadata))
    print(f"saved {out}: {choice.tube.horizon} steps, dim {choice.tube.dim}, "
          f"{choice.expert_calls['total']:,} expert calls")
    print(f"claim: {choice.metadata['claim']}")
    return 0


def _ode_system(system, duration, dt, with_action, expert, horizon):
    from tubedagger.tube.systems import ODE_SYSTEMS

    if system not in ODE_SYSTEMS:
        raise ValueError(f"--system {system!r}; allowed: {', '.join(ODE_SYSTEMS)}")
    if with_action or expert is not None or horizon is not None:
        raise ValueError("--with-action, --expert and --horizon apply to --env only (ODE systems: --duration, --dt)")
    kwargs = {k: v for k, v in (("duration", duration), ("dt", dt)) if v is not None}
    for name, value in kwargs.items():
        if not value > 0:
            raise ValueError(f"--{name} {value}; it must be > 0")
    return ODE_SYSTEMS[system](**kwargs)


def _load(path: Path):
    from tubedagger.tube import load_tube

    return load_tube(path)


def _statement(meta: dict) -> str:
    """One line: what the tube claims, from its metadata."""
    if "statement" not in meta:
        return "statement: none recorded (not built by compute_tube)"
    line = f"statement: {meta['statement']}, initial set {meta['initial_set']}"
    if meta.get("legacy_format"):
        return line + (" (a format-1 file: built before initial sets and joint bounds existed, so from the sphere, "
                       "per step; rebuild it with `tubedagger tube compute` for a joint tube)")
    line += f", bound {meta.get('bound')}"
    if meta.get("bound_status"):
        line += f": {meta['bound_status']}"  # the status may hold parentheses of its own
    return line


def _radius_words(meta: dict) -> str:
    """Which order statistic sets the radius (k of N at gamma, delta), and what a joint statement costs."""
    from tubedagger.tube.order import confidence_words, rank_words

    if meta.get("order_rank") is None:
        return "radius: the largest counted score (a tube from before the quantile rule)"
    line = "radius: " + rank_words(int(meta["order_rank"]), int(meta["samples"]), float(meta["gamma"]),
                                   float(meta.get("delta") or float("nan")), str(meta.get("quantile")))
    if meta.get("order_miss") is not None:
        line += f", confidence {confidence_words(meta['order_miss'])}"
    if meta.get("statement") == "joint" and meta.get("joint_inflation_median") is not None:
        line += (f"; joint inflation (joint radius / per-step radius) median {meta['joint_inflation_median']:.3g}, "
                 f"max {meta['joint_inflation_max']:.3g} (scale: {meta.get('joint_scale')})")
    return line


def show(path: TubePath, /, steps: int = 6) -> None:
    """Print a tube's summary: what it claims, horizon, dims, settings, samples, radius and volume over time.

    Args:
        path: Tube file.
        steps: How many evenly spaced steps to list.
    """
    import numpy as np

    from tubedagger.tube import log_volume

    if steps < 1:
        raise ValueError(f"--steps {steps}; it must be >= 1")
    tube, meta = _load(path)
    out = console(highlight=False)

    def say(text: str) -> None:
        out.print(text, markup=False)

    keys = ("gamma", "mu", "r0", "delta", "metric_type", "samples", "min_coverage", "target", "converged",
            "order_confidence", "seed", "action_noise", "expert_calls")
    settings = ", ".join(f"{k} {meta[k]:.4g}" if isinstance(meta[k], float) else f"{k} {meta[k]}"
                         for k in keys if meta.get(k) is not None)
    say(f"{path}: {meta.get('system', '?')} (env {meta.get('env')}), {meta.get('coordinates', 'state')} coordinates")
    say(f"horizon {tube.horizon} steps ({float(tube.t[-1]):.3g} s), dim {tube.dim}, "
        f"past the horizon: {tube.horizon_rule}")
    say(_statement(meta))
    if meta.get("claim"):
        say(f"claim: {meta['claim']}")
    say(settings)
    say(_radius_words(meta))
    logs = np.asarray(log_volume(tube), np.float64)
    rows = [(str(s), f"{float(tube.t[s]):.3g}", f"{float(tube.radius[s]):.4g}", f"{logs[s]:.4g}",
             f"{np.exp((logs[s] - logs[0]) / tube.dim):.4g}")
            for s in np.unique(np.linspace(0, tube.horizon - 1, steps).round().astype(int))]
    print_table(("step", "t [s]", "radius", "log volume", "(V_t/V_0)^(1/n)"), rows, justify="right", keep=(),
                out=out)


def diagnose(path: TubePath, /, settings: Annotated[DiagnoseSettings, tyro.conf.arg(name="")] = DiagnoseSettings(),
             expert: Annotated[Optional[Path], tyro.conf.arg(metavar="PATH")] = None,
             quality: bool = False) -> None:
    """How an env tube meets the loop's start states and the noisy expert's own episodes.

    Prints the fraction of the env's reset states inside slice 0 (ratio <= beta_plus and <= 1) and,
    along noisy expert episodes (executed action a* + sigma N(0, I), as in the loop's supervisor mode),
    how often the noisy expert alone would trigger a take-over, and how often it could then never hand
    back at beta_minus. The env and expert come from the tube's metadata (checked against its sha256).

    Args:
        path: Tube file (an env tube).
        settings: What to probe.
        expert: Expert checkpoint, if the tube's recorded one has moved (its sha256 must match).
        quality: Also measure the gate's operating point (`experiments.gate_quality`): false alarms (noisy
            expert episodes with a take-over at beta_plus) and missed failures (episodes of an untrained and
            a BC novice that go wrong while the ratio never crossed beta_plus), over --episodes each.
    """
    from tubedagger.experiments.tube_diagnosis import diagnose as run_diagnosis
    from tubedagger.experiments.expert_tube import resolve_for_tube

    tube, meta = _load(path)
    if not meta.get("env"):
        what = f"the ODE system {meta['system']!r}" if meta.get("system") else "no env"
        raise ValueError(f"{path} is a tube of {what}; `tube diagnose` needs an env tube built from an expert "
                         "(`tube compute --env ENV`): it probes the env's resets and the noisy expert")
    resolved = resolve_for_tube(meta, expert)
    result = run_diagnosis(tube, meta, resolved, settings).summary()
    print(f"{path}: {_statement(meta)}")
    if meta.get("auto_table"):
        from tubedagger.experiments.auto_tube import choice_words

        print(choice_words(meta))
    if meta.get("expert_calls") is not None:
        print(f"the tube cost {int(meta['expert_calls']):,} expert calls (one per step of its rollouts), paid once")
    gamma = meta.get("gamma")
    print(f"reset states inside slice 0: {result['diagnose/reset_inside']:.1%} at ratio <= 1, "
          f"{result['diagnose/reset_inside_beta_plus']:.1%} at ratio <= beta_plus = {settings.beta_plus:g} "
          f"(median ratio {result['diagnose/reset_ratio_median']:.3g}, max {result['diagnose/reset_ratio_max']:.3g}; "
          f"{settings.resets} resets)")
    if gamma is not None and 1 - result["diagnose/reset_inside"] > gamma:
        print(f"warning: slice 0 misses more than gamma = {gamma:g} of the resets: episodes start with a take-over")
    if settings.episodes:
        print(f"noisy expert (sigma {settings.sigma:g}, {settings.episodes} episodes): a take-over (ratio > "
              f"{settings.beta_plus:g}) in {result['diagnose/noisy_takeover_episodes']:.1%} of episodes, never "
              f"back below {settings.beta_minus:g} afterwards in {result['diagnose/noisy_never_hand_back_episodes']:.1%}; "
              f"{result['diagnose/noisy_steps_above_beta_plus']:.1%} of steps above beta_plus, "
              f"{result['diagnose/noisy_steps_outside']:.1%} outside the tube; ratio median "
              f"{result['diagnose/noisy_ratio_median']:.3g}, max {result['diagnose/noisy_ratio_max']:.3g}; "
              f"{int(result['diagnose/expert_calls']):,} expert calls")
        if result["diagnose/noisy_takeover_episodes"] > (gamma if gamma is not None else 0.2):
            print(_leaving_hint(meta, settings))
    if quality:
        from tubedagger.experiments.gate_quality import GateQualitySettings, gate_quality

        q = gate_quality(tube, meta, resolved, GateQualitySettings(
            episodes=max(settings.episodes, 1), sigma=settings.sigma, beta_plus=settings.beta_plus,
            seed=settings.seed)).summary()
        print(f"gate at beta_plus {settings.beta_plus:g}: false alarms in {q['gate/false_alarm']:.1%} "
              f"({q['gate/false_alarm_count']:.0f} of {q['gate/noisy_episodes']:.0f}) of the noisy expert's episodes; "
              f"missed failures in {q['gate/missed_failure']:.1%} ({q['gate/missed_failure_count']:.0f} of "
              f"{q['gate/bad_novice_count']:.0f}) of the novices' bad episodes "
              f"(untrained {q['gate/missed_failure_untrained']:.1%}, BC {q['gate/missed_failure_bc']:.1%}; "
              f"{q['gate/bad_novice_episodes']:.0%} of their episodes went wrong); {int(q['gate/expert_calls'])} "
              "expert calls")


def _leaving_hint(meta: dict, settings: DiagnoseSettings) -> str:
    """What to change when the noisy expert alone triggers take-overs in more than gamma of its episodes."""
    noise = float(meta.get("action_noise") or 0.0)
    if noise < settings.sigma:
        return (f"hint: the tube bounds the expert with action noise {noise:g}, but the loop executes its actions with "
                f"sigma {settings.sigma:g}: rebuild it with --action-noise {settings.sigma:g} (tube compute) or "
                f"action_noise = {settings.sigma:g} under [tube] (sweeps)")
    if meta.get("statement") == "per-step":
        return ("hint: a per-step tube misses gamma of the trajectories at every step, so over a whole episode the "
                "noisy expert leaves some slice almost surely: build a joint tube (--statement joint)")
    return (f"hint: the noisy expert crosses beta_plus = {settings.beta_plus:g} often: a higher beta_plus (1 is the "
            "tube's boundary) or a larger mu widens what the gate accepts")


def plot(path: TubePath, /, out_dir: defaulting("DIR", "beside the tube file", Path) = None,
         dims: tuple[int, int] = (0, 1),
         rings: defaulting("SCALE ...", "the tube gate's default beta+ and beta-; the paper's figure drew 0.7 and "
                           "0.2", tuple[float, ...]) = None) -> None:
    """Write PNG figures of a tube: 3-D view over time, volume and dims over time, nav2d top-down.

    Args:
        path: Tube file.
        out_dir: Folder for the figures.
        dims: The two dimensions to draw.
        rings: Scaled boundaries beta * r_t to draw in the nav2d view.
    """
    from tubedagger.experiments.tube_figures import write_figures
    from tubedagger.tube import load_tube_extras

    tube, meta = _load(path)
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out-dir {out_dir} is a file; give a folder")
    for scale in rings or ():
        if not scale > 0:
            raise ValueError(f"--rings {scale}; every ring must be > 0")
    written = write_figures(tube, path, meta, farthest=load_tube_extras(path).get("farthest"), out_dir=out_dir,
                            dims=tuple(dims), rings=None if rings is None else tuple(rings))
    for figure in written:
        print(f"wrote {figure}")


def _certificate(meta: dict, horizon: int) -> str:
    """The probability the imitator tube's statement gives a containment certificate (paper, appendix)."""
    if "statement" not in meta:
        return "the imitator tube records no statement, so the certificate carries no probability"
    gamma = float(meta["gamma"])
    if meta.get("bound") == "lipschitz":
        return ("the imitator tube's bound is GoTube's heuristic Lipschitz coverage, so the certificate carries no "
                "stated probability")
    from tubedagger.tube.config import start_words

    from tubedagger.tube.order import confidence_words

    start = start_words(meta["initial_set"])
    miss = meta.get("order_miss")
    if miss is None and meta.get("order_confidence") is not None:
        miss = 1.0 - float(meta["order_confidence"])
    at = f" at confidence {confidence_words(miss)}" if miss is not None else ""
    if meta["statement"] == "joint":
        return (f"a fresh imitator trajectory from {start} lies in every expert slice with joint probability "
                f">= {1 - gamma:.4g}{at}")
    return (f"the imitator tube is per-step: each step lies in the expert slice with probability >= {1 - gamma:.4g}"
            f"{at}; jointly only the union bound max(0, 1 - T gamma) = {max(0.0, 1 - horizon * gamma):.4g} "
            f"(T = {horizon}); build it with --statement joint")


MARGIN_IN_WORDS = ("margin = 1 - max over the imitator slice of |A_t (x - c_t)| / r_t of the expert slice: a "
                   "fraction of the expert slice's radius, unitless (> 0 strictly inside, 0 touching, < 0 crossing)")


def certify(imitator: Annotated[Path, tyro.conf.arg(metavar="IMITATOR_TUBE")],
            expert: Annotated[Path, tyro.conf.arg(metavar="EXPERT_TUBE")], /, per_step: bool = False,
            tol: float = 1e-9) -> int:
    """Exactly decide, per step, whether the imitator's tube lies inside the expert's; exit 0 only if all do.

    Also states the probability the certificate carries: with every slice contained, the imitator
    tube's own statement (joint: at every step at once) carries over to the expert tube.

    Args:
        imitator: The imitator's tube file.
        expert: The expert's tube file (same horizon and dimension).
        per_step: Print the margin of every step.
        tol: A step counts as contained when its margin is >= -tol (round-off allowance; the margin is a
            fraction of the expert slice's radius), in [0, 1).
    """
    import math

    from tubedagger.tube import certify as certify_tubes

    if not (math.isfinite(tol) and 0 <= tol < 1):
        raise ValueError(f"--tol {tol}; it must be in [0, 1)")
    from tubedagger.experiments.certify_run import check_recorded_starts

    inner, inner_meta = _load(imitator)
    outer, outer_meta = _load(expert)
    check_recorded_starts(inner_meta, outer_meta, inner.horizon, outer.horizon)  # other starts: no certificate
    report = certify_tubes(inner, outer, tol=tol)
    if per_step:
        for s, (ok, margin) in enumerate(zip(report.contained, report.margin)):
            print(f"step {s}: {'inside' if ok else 'NOT inside'} (margin {margin:+.4g})")
    status = ("all contained" if report.all_contained else
              f"{int(report.contained.sum())} contained, NOT contained: first violation at step {report.first_violation}")
    print(f"{report.steps_checked} steps checked: {status}; smallest margin {report.margin.min():+.4g} at step "
          f"{int(report.margin.argmin())}")
    print(f"{MARGIN_IN_WORDS}; a step counts as contained when its margin is >= -{tol:g} (the tolerance --tol, "
          "for floating-point round-off)")
    verdict = "certificate" if report.all_contained else "no certificate (not contained); had it held"
    print(f"{verdict}: {_certificate(inner_meta, inner.horizon)}")
    return 0 if report.all_contained else 1


def _parse_boxes(unsafe: str, meta: dict):
    import numpy as np

    if not Path(unsafe).is_file() and unsafe.isidentifier():  # a named set of the env's picture: nav2d's walls
        from tubedagger.envs.registry import env_picture

        picture = env_picture(meta.get("env"))
        if picture is None:
            raise ValueError(f"--unsafe {unsafe} names an unsafe set of the env's picture, but this tube's env "
                             f"{meta.get('env')!r} has none; allowed: a JSON file of box rows")
        return picture.unsafe(unsafe)
    if Path(unsafe).is_file():
        try:
            rows = json.loads(Path(unsafe).read_text(encoding="utf-8"))
            boxes = np.asarray(rows, np.float64)
        except (UnicodeDecodeError, json.JSONDecodeError, TypeError, ValueError) as error:
            raise ValueError(f"--unsafe {unsafe}: not a JSON table of box rows [lo_1..lo_k, hi_1..hi_k] "
                             f"({error})") from None
        return boxes  # its values: checked with the tube's dimension by boxes_intersect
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
        print(f"{tube.horizon} steps checked against {len(boxes)} box{'es' if len(boxes) != 1 else ''}: no slice "
              "meets an unsafe box")
        return 0
    for b in np.flatnonzero(hits.any(axis=0)):
        met = np.flatnonzero(hits[:, b])
        print(f"box {b} {boxes[b].tolist()}: met at {met.size} steps, first at step {met[0]}")
    print(f"{tube.horizon} steps checked: {steps.size} slices meet unsafe boxes, first at step {steps[0]}")
    return 1


TUBE_COMMANDS = {"compute": compute, "show": show, "diagnose": diagnose, "plot": plot, "certify": certify,
                 "check": check}
