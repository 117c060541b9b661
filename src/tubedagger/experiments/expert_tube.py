"""The one path from an env + expert checkpoint to a reach-tube, used by `tubedagger tube` and by sweeps.

    resolved = resolve_expert("nav2d", None)             # the shipped expert: loaded once, hashed once
    tube, report, metadata = build_tube(resolved, GoTubeConfig(), with_action=False, horizon=None)
    tube, info = ensure_tube(run_dir / "tubes" / "obs.npz", resolved, settings, with_action=False, horizon=200)
    diagnosis = diagnose(tube, metadata, resolved)       # resets inside slice 0, noisy expert episodes

* `resolve_expert(env_name, expert)` -> `ResolvedExpert` (expert, path,
  sha256, env_name): `expert` None means the expert shipped for the env.
  An unknown env is an error listing the valid names; an env without a
  shipped expert is an error listing the envs that have one.
* `expert_closed_loop(resolved, horizon=, with_action=)`: the env the expert
  was trained on under its deterministic policy (`tube.systems.env_closed_loop`).
* `build_tube(resolved, settings, with_action=, horizon=, seed=)` ->
  (tube, report, metadata). `settings` is a `GoTubeConfig` or a subclass
  (the sweep's `TubeSettings`); only its `GoTubeConfig` fields are used,
  `horizon` is passed on its own (None: the env's episode length). The
  metadata records the expert (path, sha256), the variant ("obs" or
  "obs+action") and `settings` with its `settings_hash`, which is what a
  stored tube is checked against.
* `ensure_tube(path, resolved, settings, with_action=, horizon=)` ->
  (tube, `TubeInfo`): loads the tube at `path` after checking env,
  dimension, variant and settings hash (a mismatch is a `TubeFileError`
  that says how to rebuild), or computes it, refuses it when it did not
  converge (`TubeNotConverged`) unless `allow_unconverged`, and saves it
  atomically with its figures. `TubeInfo.scalars` holds what a sweep
  records in its results (keys below), `TubeInfo.warnings` what it must
  show, `TubeInfo.reset_ratios` the slice-0 ratios of the env's reset
  states (`TubeInfo.reset_inside(beta)`: the fraction at or below beta).
* `diagnose(tube, metadata, resolved, settings=DiagnoseSettings())` ->
  `Diagnosis`: the fraction of reset states inside slice 0 (at beta_plus
  and at 1) and the ratio along noisy expert episodes (the executed action
  a* + sigma N(0, I), clipped, as the loop's supervisor mode executes it):
  how often the noisy expert alone would trigger a take-over, and how often
  it could then never hand back at beta_minus.
* `write_figures(tube, path, metadata, farthest=)`: the tube's figures
  beside its file; the nav2d top-down view with TubeDAgger's beta
  boundaries is drawn here and nowhere else.

`TubeInfo.scalars` keys: tube/statement, tube/initial_set, tube/bound,
tube/converged, tube/coverage (the bound reached, worst step),
tube/order_confidence, tube/samples, tube/gamma, tube/delta,
tube/settings_hash, tube/claim, tube/reset_inside (fraction of reset states
with ratio <= 1 at slice 0), tube/reset_ratio_median, tube/reset_ratio_max,
tube/reset_miss_exceeds_gamma (1.0 when slice 0 misses more than gamma of
the resets), tube/quantile, tube/order_rank (k of the radius's order
statistic), tube/order_miss (its exact miss probability),
tube/joint_inflation_median and _max (joint radius / per-step radius),
tube/expert_calls (what the tube's rollouts asked of the expert: one call
per step), tube/space, tube/warnings (the warnings joined by " | ", "" if
none).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tubedagger.tube.config import GoTubeConfig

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
VARIANTS = {False: "obs", True: "obs+action"}
SPACES = ("obs", "obs+action", "state")
"""An env tube's space (its variant): observations, observations + the expert's action, or the physical
state (q, qd) of the env protocol (root position included)."""


def space_of(with_action: bool, space: str | None) -> str:
    """The tube's space: `space` when given (one of SPACES), else "obs+action" / "obs" by `with_action`."""
    if space is None:
        return VARIANTS[bool(with_action)]
    if space not in SPACES:
        raise ValueError(f"space = {space!r}; allowed: {', '.join(SPACES)}")
    return space


def space_dim(resolved: "ResolvedExpert", space: str) -> int:
    """The dimension of a tube over `space` for this expert's env."""
    expert = resolved.expert
    if space == "state":
        from tubedagger.envs.state import state_size

        return state_size(_env(resolved))
    return expert.obs_size + (expert.action_size if space == "obs+action" else 0)


class TubeNotConverged(ValueError):
    """A tube whose bound did not reach its target, refused without allow_unconverged."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class ResolvedExpert:
    """An expert loaded and hashed once: what every tube of a sweep is built from."""

    expert: Any
    """The loaded `tubedagger.experts.Expert`."""
    path: Path
    """The checkpoint directory (or Brax pickle) it was loaded from."""
    sha256: str
    """`checkpoint_hash(path)`, taken when it was loaded."""
    env_name: str


def checkpoint_hash(path) -> str:
    """sha256 of an expert checkpoint (a directory: every file's name and bytes, sorted; or one file)."""
    path, digest = Path(path), hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for file in files:
        digest.update(file.relative_to(path).as_posix().encode() if path.is_dir() else b"")
        digest.update(file.read_bytes())
    return digest.hexdigest()


def resolve_expert(env_name: str, expert: str | Path | None = None) -> ResolvedExpert:
    """Load the expert for `env_name` (a checkpoint path, or None for the shipped one) and hash it.

    ValueError: an unknown env (naming the valid ones), no shipped expert for
    the env (naming those that have one), or an expert for another env.
    """
    from tubedagger.envs.registry import env_spec
    from tubedagger.experts import SHIPPED_EXPERTS, load_expert, shipped_expert_path

    env_spec(env_name)  # an unknown env: ValueError naming the valid ones
    if expert is None:
        if env_name not in SHIPPED_EXPERTS:
            raise ValueError(f"env {env_name!r} has no shipped expert; give an expert checkpoint (--expert PATH); "
                             f"experts ship for {', '.join(SHIPPED_EXPERTS)}; the paper's authors published theirs "
                             "(GitHub FranzKnut/jax_rl_util; import one with `tubedagger import-expert`: README "
                             "\"The paper's large envs\")")
        path = shipped_expert_path(env_name)
    else:
        path = Path(expert)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # brax pickles warn about their format; we check the sizes
        loaded = load_expert(path, env_name=env_name)
    if loaded.env_name not in (None, env_name):
        raise ValueError(f"expert {path} is for env {loaded.env_name!r}, not {env_name!r}")
    return ResolvedExpert(expert=loaded, path=path, sha256=checkpoint_hash(path), env_name=env_name)


def _env(resolved: ResolvedExpert):
    from tubedagger.experts import expert_env

    # No episode wrapper: the closed loop runs its own horizon and holds the state after `done`.
    return expert_env(resolved.expert, episode_length=None)


def _horizon(resolved: ResolvedExpert, horizon: int | None) -> int:
    from tubedagger.envs.registry import env_spec

    if horizon is None:
        return env_spec(resolved.env_name).episode_length
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon = {horizon!r}; it must be an integer >= 1 (or None: the env's episode length)")
    return horizon


def expert_closed_loop(resolved: ResolvedExpert, *, horizon: int | None = None, with_action: bool = False,
                       action_noise: float = 0.0, space: str | None = None):
    """The expert's env under its deterministic policy as a `ClosedLoop` (horizon None: the episode length).

    `action_noise` σ > 0: the expert's executed action carries N(0, σ²I) noise, clipped to [-1, 1], as in
    the interactive loop's supervisor mode (reset starts only).
    """
    from tubedagger.tube.systems import env_closed_loop

    metadata = {"system": resolved.env_name, "obs_mask": resolved.expert.metadata.get("obs_mask"),
                "expert_path": str(resolved.path), "expert_hash": resolved.sha256}
    # The env is built from the checkpoint's metadata and the policy from its parameters: the env's name and
    # the checkpoint's sha256 name all the closed loop closes over (with this code), so its tube programs can
    # be kept on disk (`tube.gotube.compute_tube(store=)`).
    program_id = {"env": resolved.env_name, "expert_hash": resolved.sha256}
    return env_closed_loop(_env(resolved), resolved.expert.policy(deterministic=True),
                           horizon=_horizon(resolved, horizon), space=space_of(with_action, space),
                           env_name=resolved.env_name, metadata=metadata, action_noise=action_noise,
                           program_id=program_id)


def gotube_config(settings: GoTubeConfig) -> GoTubeConfig:
    """The `GoTubeConfig` fields of `settings` alone (a sweep's TubeSettings adds `horizon`)."""
    if not isinstance(settings, GoTubeConfig):
        raise ValueError(f"settings must be a GoTubeConfig (or a subclass), got {type(settings).__name__}")
    return GoTubeConfig(**{f.name: getattr(settings, f.name) for f in dataclasses.fields(GoTubeConfig)})


def settings_record(resolved: ResolvedExpert, settings: GoTubeConfig, *, with_action: bool = False,
                    horizon: int | None, seed: int = 0, action_noise: float = 0.0, space: str | None = None) -> dict:
    """What determines a tube: env, expert hash, variant, horizon, seed and every GoTube setting.

    The initial set is recorded as resolved (None means "reset" for an env),
    so a tube built before a default changed is never taken for a new one.
    """
    config = gotube_config(settings)
    gotube = dataclasses.asdict(config)
    gotube["initial_set"] = config.initial_set or "reset"
    gotube["quantile"] = config.quantile_rule
    record = {"env": resolved.env_name, "expert_hash": resolved.sha256, "variant": space_of(with_action, space),
              "horizon": _horizon(resolved, horizon), "seed": int(seed), "gotube": gotube}
    if action_noise:  # recorded only when used, so noise-free tubes keep their hash
        if gotube["initial_set"] != "reset":
            raise ValueError(f"action_noise = {action_noise!r} needs initial_set 'reset' (noisy rollouts draw their "
                             f"noise from the reset key); got initial_set {gotube['initial_set']!r}")
        record["action_noise"] = float(action_noise)
    return record


def settings_hash(record: dict) -> str:
    """16 hex digits of sha256 over the record's sorted JSON."""
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]


def build_tube(resolved: ResolvedExpert, settings: GoTubeConfig, *, with_action: bool = False,
               horizon: int | None, seed: int = 0, progress_fn: Callable[[int, dict], None] | None = None,
               action_noise: float = 0.0, space: str | None = None):
    """Compute the expert's tube; return (tube, report, metadata). Emits CoverageWarning when unconverged.

    `action_noise` σ > 0 builds the tube of the noisy expert (see `expert_closed_loop`): the states the
    loop's supervisor mode visits, which a tube of the deterministic expert does not bound.
    """
    import jax

    from tubedagger.programs.cache import program_store
    from tubedagger.tube.gotube import compute_tube, tube_metadata

    config = gotube_config(settings)
    record = settings_record(resolved, config, with_action=with_action, horizon=horizon, seed=seed,
                             action_noise=action_noise, space=space)
    system = expert_closed_loop(resolved, horizon=record["horizon"], space=record["variant"],
                                action_noise=action_noise)
    tube, report = compute_tube(system, config, key=jax.random.PRNGKey(seed), progress_fn=progress_fn,
                                store=program_store())
    metadata = tube_metadata(system, config, report, seed=seed)
    metadata.update(variant=record["variant"], settings=record, settings_hash=settings_hash(record))
    if action_noise:
        metadata["claim"] = (f"{metadata.get('claim', '')} (trajectories of the expert whose executed actions carry "
                             f"N(0, {action_noise:g}^2) noise, clipped)")
    return tube, report, metadata


def not_converged_message(metadata: dict) -> str:
    """Why an unconverged tube is refused, and only what would help: more samples, a looser claim, or, for a
    Lipschitz tube, the order bound (an order tube is refused only for want of samples)."""
    from tubedagger.tube.gotube import bound_words

    bound = metadata.get("bound")
    reached = bound_words(bound, float(metadata.get("min_coverage", 0.0)), float(metadata.get("target", float("nan"))),
                          float(metadata.get("gamma", float("nan"))))
    looser = "a larger delta or gamma (a weaker claim)" if bound == "order" else "bound 'order'"
    return (f"the tube did not converge: its {bound} bound reached {reached} after {metadata.get('samples')} "
            f"samples; raise max_samples, use {looser}, or allow an unconverged tube (--allow-unconverged, "
            "allow_unconverged=True)")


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


@dataclasses.dataclass(frozen=True, kw_only=True)
class DiagnoseSettings:
    """How `diagnose` probes a tube; sigma and the betas default to the loop's defaults (HParams)."""

    resets: int = 1000
    """Reset states drawn for the slice-0 check."""
    episodes: int = 64
    """Noisy expert episodes (0: skip them)."""
    sigma: float = 0.1
    """Std of the Gaussian noise on the executed expert action, as in the loop's supervisor mode."""
    beta_plus: float = 0.8
    """Take-over threshold on the tube ratio."""
    beta_minus: float = 0.5
    """Hand-back threshold on the tube ratio."""
    action_low: float = -1.0
    """Lower bound of the executed action (clipped to [action_low, action_high], as in the loop)."""
    action_high: float = 1.0
    """Upper bound of the executed action."""
    seed: int = 0
    """Seed of the resets and of the noisy episodes (keys no tube build uses)."""

    def __post_init__(self):
        checks = [
            ("resets", isinstance(self.resets, int) and self.resets >= 1, "an integer >= 1"),
            ("episodes", isinstance(self.episodes, int) and self.episodes >= 0, "an integer >= 0"),
            ("sigma", math.isfinite(self.sigma) and self.sigma >= 0, "a finite number >= 0"),
            ("beta_plus", math.isfinite(self.beta_plus) and self.beta_plus > 0, "a finite number > 0"),
            ("beta_minus", math.isfinite(self.beta_minus) and 0 <= self.beta_minus <= self.beta_plus,
             f"in [0, beta_plus = {self.beta_plus}]"),
            ("action_high", self.action_low < self.action_high, f"> action_low = {self.action_low}"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r}; it must be {allowed}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Diagnosis:
    """How a tube meets the states the loop starts from and the noisy expert's own episodes."""

    settings: DiagnoseSettings
    reset_ratios: np.ndarray
    """(resets,) ratio |A_0 (y_0 - c_0)| / r_0 of each reset state's tube coordinates."""
    episode_ratios: np.ndarray | None
    """(episodes, T) ratio along each noisy expert episode (NaN after it ended), or None."""

    def reset_inside(self, beta: float = 1.0) -> float:
        """Fraction of reset states with ratio <= beta at slice 0."""
        return float(np.mean(self.reset_ratios <= beta))

    def summary(self) -> dict[str, float]:
        """Scalars (prefix diagnose/)."""
        s = self.settings
        out = {"diagnose/reset_inside": self.reset_inside(1.0),
               "diagnose/reset_inside_beta_plus": self.reset_inside(s.beta_plus),
               "diagnose/reset_ratio_median": float(np.median(self.reset_ratios)),
               "diagnose/reset_ratio_max": float(np.max(self.reset_ratios))}
        if self.episode_ratios is not None:
            ratios = self.episode_ratios
            alive = np.isfinite(ratios)
            above = np.where(alive, ratios > s.beta_plus, False)
            taken = above.any(axis=1)
            first = np.where(taken, np.argmax(above, axis=1), ratios.shape[1])
            later = np.arange(ratios.shape[1])[None, :] > first[:, None]
            handed_back = (np.where(alive, ratios < s.beta_minus, False) & later).any(axis=1)
            out.update({
                "diagnose/noisy_takeover_episodes": float(taken.mean()),
                "diagnose/noisy_never_hand_back_episodes": float((taken & ~handed_back).mean()),
                "diagnose/noisy_steps_above_beta_plus": float(above.sum() / max(alive.sum(), 1)),
                "diagnose/noisy_steps_outside": float(np.where(alive, ratios > 1.0, False).sum() / max(alive.sum(), 1)),
                "diagnose/noisy_ratio_median": float(np.median(ratios[alive])),
                "diagnose/noisy_ratio_max": float(np.max(ratios[alive])),
                "diagnose/expert_calls": float(alive.sum()),  # one per live step of the noisy episodes
            })
        return out


def tube_space(metadata: dict) -> str:
    """The space ("obs", "obs+action", "state") of an env tube, from its recorded coordinates."""
    from tubedagger.tube.tube import SPACE_OF

    coordinates = metadata.get("coordinates")
    if coordinates not in SPACE_OF:
        raise ValueError(f"the tube's coordinates are {coordinates!r}; diagnosis needs an env tube over "
                         f"{', '.join(map(repr, SPACE_OF))}")
    return SPACE_OF[coordinates]


def coordinates_fn(space: str, env) -> Callable:
    """(env state, obs, action) -> the tube's x for `space`: what the tube gate compares in the loop."""
    from tubedagger.envs.state import physical_state
    import jax.numpy as jnp

    if space == "state":
        return lambda state, obs, action: physical_state(env, state)
    if space == "obs+action":
        return lambda state, obs, action: jnp.concatenate([obs, action])
    return lambda state, obs, action: obs


def resolve_for_tube(metadata: dict, expert: str | Path | None = None) -> ResolvedExpert:
    """The expert a tube was built from (its recorded checkpoint, or `expert`), checked against its sha256."""
    env = metadata.get("env")
    if not env:
        raise ValueError("the tube records no env; diagnosis needs an env tube built from an expert")
    path = expert if expert is not None else metadata.get("expert_path")
    resolved = resolve_expert(env, path)
    recorded = metadata.get("expert_hash")
    if recorded and resolved.sha256 != recorded:
        raise ValueError(f"expert {resolved.path} has sha256 {resolved.sha256[:12]}..., but the tube was built from "
                         f"{recorded[:12]}...; give the tube's own expert (--expert PATH)")
    return resolved


def diagnose(tube, metadata: dict, resolved: ResolvedExpert, settings: DiagnoseSettings | None = None) -> Diagnosis:
    """Ratios of the env's reset states at slice 0 and along noisy expert episodes (see the module docstring)."""
    import jax
    import jax.numpy as jnp

    from tubedagger.envs.rollout import noisy_expert_action
    from tubedagger.tube.tube import ratio

    settings = settings or DiagnoseSettings()
    space = tube_space(metadata)
    env, expert = _env(resolved), resolved.expert
    policy = expert.policy(deterministic=True)
    if tube.dim != space_dim(resolved, space):
        raise ValueError(f"the tube has dim {tube.dim}, but the expert's {space} coordinates have "
                         f"{space_dim(resolved, space)}")
    key = jax.random.PRNGKey(settings.seed)
    reset_key, episode_key = jax.random.split(key)
    coordinates = coordinates_fn(space, env)

    # The tube is an argument, not a constant of the program: tubes of one shape share one compilation
    # (and the persistent cache's entry).
    @jax.jit
    def reset_ratios(tube, keys):
        def one(k):
            state = env.reset(k)
            return ratio(tube, 0, coordinates(state, state.obs, policy(state.obs, k)))

        return jax.vmap(one)(keys)

    resets = np.asarray(reset_ratios(tube, jax.random.split(reset_key, settings.resets)))
    episodes = None
    if settings.episodes:
        horizon = tube.horizon

        @jax.jit
        def episode_ratios(tube, keys):
            def one(k):
                reset_k, noise_k = jax.random.split(k)
                noise = jax.random.normal(noise_k, (horizon, expert.action_size))

                def step(carry, inputs):
                    state, alive = carry
                    t, eps = inputs
                    proposal = policy(state.obs, k)
                    action = noisy_expert_action(proposal, settings.sigma * eps, low=settings.action_low,
                                                 high=settings.action_high)
                    # An obs+action tube's y_t holds the policy's own action (`tube.systems.env_rollout`), as the
                    # gate compares the proposal, not the executed noisy action.
                    value = jnp.where(alive > 0, ratio(tube, t, coordinates(state, state.obs, proposal)), jnp.nan)
                    stepped = env.step(state, action)
                    return (stepped, alive * (1.0 - stepped.done)), value

                carry = (env.reset(reset_k), jnp.ones(()))
                return jax.lax.scan(step, carry, (jnp.arange(horizon), noise))[1]

            return jax.vmap(one)(keys)

        episodes = np.asarray(episode_ratios(tube, jax.random.split(episode_key, settings.episodes)))
    return Diagnosis(settings=settings, reset_ratios=resets, episode_ratios=episodes)


@dataclasses.dataclass(frozen=True, kw_only=True)
class TubeInfo:
    """What a sweep records about the tube it uses (see the module docstring for the keys)."""

    scalars: dict
    warnings: tuple[str, ...]
    reset_ratios: np.ndarray | None
    """(resets,) slice-0 ratios of the env's reset states (None when not checked)."""
    metadata: dict

    def reset_inside(self, beta: float) -> float:
        """Fraction of reset states with ratio <= beta at slice 0 (NaN when not checked)."""
        return float("nan") if self.reset_ratios is None else float(np.mean(self.reset_ratios <= beta))


def _float(value) -> float:
    """A metadata number as a float; NaN where it is absent (None), so results columns stay numeric."""
    return float("nan") if value is None else float(value)


def _space_words(coordinates) -> str:
    """A tube's recorded coordinates as its space name ("obs", "obs+action", "state"), "" when none."""
    from tubedagger.tube.tube import SPACE_OF

    return SPACE_OF.get(coordinates, coordinates or "")


def tube_info(metadata: dict, *, reset_ratios: np.ndarray | None = None, extra_warnings=()) -> TubeInfo:
    """The scalars and warnings of a tube from its metadata and (optionally) its reset ratios."""
    gamma = float(metadata.get("gamma", float("nan")))
    found = list(metadata.get("warnings", [])) + list(extra_warnings)
    if not metadata.get("converged", False):
        found.append("the tube is used although it did not converge: " + not_converged_message(metadata))
    scalars = {
        "tube/statement": metadata.get("statement"), "tube/initial_set": metadata.get("initial_set"),
        "tube/bound": metadata.get("bound"), "tube/converged": bool(metadata.get("converged", False)),
        "tube/coverage": float(metadata.get("min_coverage", float("nan"))),
        "tube/order_confidence": _float(metadata.get("order_confidence")),
        "tube/samples": int(metadata.get("samples", 0)), "tube/gamma": gamma,
        "tube/delta": _float(metadata.get("delta")),
        "tube/settings_hash": metadata.get("settings_hash", ""), "tube/claim": metadata.get("claim", ""),
        "tube/action_noise": float(metadata.get("action_noise") or 0.0),
        "tube/quantile": metadata.get("quantile") or "max",
        "tube/order_rank": _float(metadata.get("order_rank")),
        "tube/order_miss": _float(metadata.get("order_miss")),
        "tube/joint_inflation_median": _float(metadata.get("joint_inflation_median")),
        "tube/joint_inflation_max": _float(metadata.get("joint_inflation_max")),
        "tube/expert_calls": _float(metadata.get("expert_calls")),
        "tube/space": _space_words(metadata.get("coordinates")),
    }
    if reset_ratios is not None:
        inside = float(np.mean(reset_ratios <= 1.0))
        scalars.update({"tube/reset_inside": inside, "tube/reset_ratio_median": float(np.median(reset_ratios)),
                        "tube/reset_ratio_max": float(np.max(reset_ratios)),
                        "tube/reset_miss_exceeds_gamma": float(1.0 - inside > gamma)})
        if 1.0 - inside > gamma:
            found.append(f"slice 0 misses {1 - inside:.1%} of the env's reset states (more than gamma = {gamma:g}; "
                         f"median ratio {np.median(reset_ratios):.3g}): episodes that start there begin with a "
                         "take-over; build the tube from initial_set 'reset'")
    scalars["tube/warnings"] = " | ".join(found)
    return TubeInfo(scalars=scalars, warnings=tuple(found), reset_ratios=reset_ratios, metadata=metadata)


def check_stored(path: Path, metadata: dict, record: dict) -> None:
    """Raise TubeFileError unless the tube at `path` was built from `record` (see `settings_record`)."""
    from tubedagger.tube.io import TubeFileError

    rebuild = f"delete {path} to rebuild it, or use a new run folder"
    if metadata.get("legacy_format") or "settings_hash" not in metadata:
        raise TubeFileError(f"{path} was written before tubes recorded their settings (no settings_hash); {rebuild}")
    if metadata.get("variant") != record["variant"]:
        raise TubeFileError(f"{path} is a tube of variant {metadata.get('variant')!r}, expected "
                            f"{record['variant']!r}; {rebuild}")
    if metadata.get("settings_hash") != settings_hash(record):
        stored = metadata.get("settings", {})
        flat_old = {**{k: v for k, v in stored.items() if k != "gotube"}, **stored.get("gotube", {})}
        flat_new = {**{k: v for k, v in record.items() if k != "gotube"}, **record["gotube"]}
        changed = sorted(k for k in set(flat_old) | set(flat_new) if flat_old.get(k) != flat_new.get(k))
        shown = ", ".join(f"{k} {flat_old.get(k)!r} -> {flat_new.get(k)!r}" for k in changed) or "settings hash"
        raise TubeFileError(f"{path} was built with other settings ({shown}); {rebuild}")


def ensure_tube(path, resolved: ResolvedExpert, settings: GoTubeConfig, *, with_action: bool = False,
                horizon: int | None, seed: int = 0, progress_fn: Callable[[int, dict], None] | None = None,
                allow_unconverged: bool = False, check_resets: bool = True, resets: int = 1000,
                action_noise: float = 0.0, space: str | None = None):
    """The tube at `path`, verified, or computed and saved there with its figures; return (tube, TubeInfo).

    A stored tube must match env, dimension, variant and settings hash
    (TubeFileError naming what differs, and how to rebuild). An unconverged
    tube (stored or new) raises TubeNotConverged unless `allow_unconverged`;
    a new one is then not saved. `check_resets` measures slice 0 against
    `resets` of the env's reset states (`TubeInfo.reset_ratios`) and warns
    when it misses more than gamma of them.
    """
    from tubedagger.tube.gotube import CoverageWarning
    from tubedagger.tube.io import load_tube, save_tube

    path = Path(path)
    record = settings_record(resolved, settings, with_action=with_action, horizon=horizon, seed=seed,
                             action_noise=action_noise, space=space)
    dim = space_dim(resolved, record["variant"])
    if path.exists():
        tube, metadata = load_tube(path, expect_env=resolved.env_name, expect_dim=dim)
        check_stored(path, metadata, record)  # env and dimension: load_tube checked them
        if not metadata.get("converged") and not allow_unconverged:
            raise TubeNotConverged(f"{path}: " + not_converged_message(metadata))
    else:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CoverageWarning)
            tube, report, metadata = build_tube(resolved, settings, with_action=with_action, horizon=horizon,
                                                seed=seed, progress_fn=progress_fn, action_noise=action_noise,
                                                space=record["variant"])
        if not report.converged and not allow_unconverged:
            raise TubeNotConverged(not_converged_message(metadata))
        metadata["warnings"] = [str(w.message) for w in caught if issubclass(w.category, CoverageWarning)]
        save_tube(tube, path, metadata, extras={"farthest": report.farthest, "coverage": report.coverage,
                                                "scale": report.scale, "per_step_radius": report.per_step_radius})
        write_figures(tube, path, metadata, farthest=report.farthest)
    ratios = None
    if check_resets:
        ratios = diagnose(tube, metadata, resolved, DiagnoseSettings(resets=resets, episodes=0, seed=seed)).reset_ratios
    return tube, tube_info(metadata, reset_ratios=ratios)


__all__ = [
    "gate_rings", "DiagnoseSettings", "Diagnosis", "ResolvedExpert", "TubeInfo", "TubeNotConverged",
    "build_tube", "check_stored", "checkpoint_hash", "diagnose", "ensure_tube", "expert_closed_loop",
    "gotube_config", "resolve_expert", "resolve_for_tube", "settings_hash", "settings_record", "tube_info",
    "write_figures",
]
