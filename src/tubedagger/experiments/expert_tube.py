"""The expert a tube is built from, and its GoTube-style tube: the one path from an env + expert checkpoint
to a noisy-expert reach-tube, used by `tubedagger tube`, sweeps and certificates.

    resolved = resolve_expert("nav2d", None)             # the shipped expert: loaded once, hashed once
    tube, report, metadata = build_tube(resolved, GoTubeConfig(), with_action=False, horizon=None)

* `resolve_expert(env_name, expert)` -> `ResolvedExpert` (expert, path,
  sha256, env_name): `expert` None means the expert shipped for the env.
  An unknown env is an error listing the valid names; an env without a
  shipped expert is an error listing the envs that have one.
  `resolve_for_tube(metadata)` is the expert a stored tube was built from,
  checked against its recorded sha256.
* `expert_closed_loop(resolved, horizon=, with_action=)`: the env the expert
  was trained on under its deterministic policy (`tube.systems.env_closed_loop`).
* `build_tube(resolved, settings, with_action=, horizon=, seed=)` ->
  (tube, report, metadata). `settings` is a `GoTubeConfig` or a subclass
  (the sweep's `TubeSettings`); only its `GoTubeConfig` fields are used,
  `horizon` is passed on its own (None: the env's episode length). The
  metadata records the expert (path, sha256), the variant ("obs" or
  "obs+action") and `settings` with its `settings_hash`, which is what a
  stored tube is checked against (`settings_record`).

Beside it, not inside: a sweep's choice of construction
(`experiments.tube_sources`: this one is the "gotube" source), storage
(`experiments.tube_store.ensure_tube`), diagnosis
(`experiments.tube_diagnosis`) and figures (`experiments.tube_figures`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from pathlib import Path
from typing import Any, Callable

from tubedagger.tube.config import GoTubeConfig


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

        return state_size(closed_loop_env(resolved))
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
    """Load the expert for `env_name` and hash it: a checkpoint path, 'module:attr' of a policy expert
    (`experts.policy_expert`: any jittable JAX policy, or a factory of one), or None for the shipped one.

    ValueError: an unknown env (naming the valid ones), no shipped expert for
    the env (naming those that have one), or an expert for another env.
    """
    from tubedagger.envs.registry import env_spec
    from tubedagger.experts import SHIPPED_EXPERTS, load_expert, shipped_expert_path
    from tubedagger.experts.policy_expert import expert_digest, is_policy_name, load_policy_expert

    env_spec(env_name)  # an unknown env: ValueError naming the valid ones
    if expert is None:
        if env_name not in SHIPPED_EXPERTS:
            raise ValueError(f"env {env_name!r} has no shipped expert; give an expert checkpoint (--expert PATH); "
                             f"experts ship for {', '.join(SHIPPED_EXPERTS)}; the paper's authors published theirs "
                             "(GitHub FranzKnut/jax_rl_util; import one with `tubedagger import-expert`: "
                             "docs/experts.md \"The paper's large envs\")")
        path = shipped_expert_path(env_name)
    elif is_policy_name(expert) and not Path(expert).exists():
        loaded = load_policy_expert(str(expert), env_name)
        return ResolvedExpert(expert=loaded, path=Path(str(expert)), sha256=expert_digest(str(expert), loaded),
                              env_name=env_name)
    else:
        path = Path(expert)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # brax pickles warn about their format; we check the sizes
        loaded = load_expert(path, env_name=env_name)
    if loaded.env_name not in (None, env_name):
        raise ValueError(f"expert {path} is for env {loaded.env_name!r}, not {env_name!r}")
    return ResolvedExpert(expert=loaded, path=path, sha256=checkpoint_hash(path), env_name=env_name)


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


def closed_loop_env(resolved: ResolvedExpert):
    """The env the expert was trained on, without an episode wrapper (a closed loop runs its own horizon)."""
    from tubedagger.experts import expert_env

    # No episode wrapper: the closed loop runs its own horizon and holds the state after `done`.
    return expert_env(resolved.expert, episode_length=None)


def episode_horizon(resolved: ResolvedExpert, horizon: int | None) -> int:
    """`horizon`, checked, or the env's episode length where it is None."""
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
    return env_closed_loop(closed_loop_env(resolved), resolved.expert.policy(deterministic=True),
                           horizon=episode_horizon(resolved, horizon), space=space_of(with_action, space),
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
              "horizon": episode_horizon(resolved, horizon), "seed": int(seed), "gotube": gotube}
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
