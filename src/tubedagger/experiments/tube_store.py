"""A run folder's tube: verified if stored, else built by its source and saved with its figures.

    tube, info = ensure_tube(run_dir / "tubes" / "obs.npz", source, TubeRequest(resolved=..., space="obs",
                                                                                 horizon=200))

`ensure_tube(path, source, request)` -> (tube, `TubeInfo`): loads the tube
at `path` after checking env, dimension, variant and the hash of the
source's record (a mismatch is a `TubeFileError` that says how to rebuild),
or builds it with the source (`experiments.tube_sources`), refuses it when
it did not converge (`TubeNotConverged`) unless `allow_unconverged`, and
saves it atomically with its figures (`experiments.tube_figures`).
`TubeInfo.scalars` holds what a sweep records in its results (keys below),
`TubeInfo.warnings` what it must show, `TubeInfo.reset_ratios` the slice-0
ratios of the env's reset states (`TubeInfo.reset_inside(beta)`: the
fraction at or below beta).

`TubeInfo.scalars` keys: tube/statement, tube/initial_set, tube/bound,
tube/converged, tube/coverage (the bound reached, worst step),
tube/order_confidence, tube/samples, tube/gamma, tube/delta,
tube/settings_hash, tube/claim, tube/reset_inside (fraction of reset states
with ratio <= 1 at slice 0), tube/reset_ratio_median, tube/reset_ratio_max,
tube/reset_miss_exceeds_gamma (1.0 when slice 0 misses more than gamma of
the resets), tube/quantile, tube/order_rank (k of the radius's order
statistic), tube/order_miss (its exact miss probability),
tube/joint_inflation_median and _max (joint radius / per-step radius),
tube/expert_calls (what the tube cost the expert: a compiled tube's rollouts
ask once per step, a recorded tube's steps were paid when recorded),
tube/space, tube/warnings (the warnings joined by " | ", "" if none).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from tubedagger.experiments.expert_tube import TubeNotConverged, not_converged_message, settings_hash, space_dim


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
        flat_old, flat_new = _flat(stored), _flat(record)
        changed = sorted(k for k in set(flat_old) | set(flat_new) if flat_old.get(k) != flat_new.get(k))
        shown = ", ".join(f"{k} {flat_old.get(k)!r} -> {flat_new.get(k)!r}" for k in changed) or "settings hash"
        raise TubeFileError(f"{path} was built with other settings ({shown}); {rebuild}")


def _flat(record: dict) -> dict:
    """A settings record with its nested tables (GoTube's, a recorded tube's config) flattened one level."""
    flat = {}
    for key, value in record.items():
        flat.update(value if isinstance(value, dict) else {key: value})
    return flat


def ensure_tube(path, source, request, *, allow_unconverged: bool = False, check_resets: bool = True,
                resets: int = 1000):
    """The tube at `path`, verified, or built by `source` (a `TubeSource`) for `request` (a `TubeRequest`)
    and saved there with its figures; return (tube, TubeInfo).

    A stored tube must match env, dimension, variant and the hash of the
    source's record (TubeFileError naming what differs, and how to
    rebuild). An unconverged tube (stored or new) raises TubeNotConverged
    unless `allow_unconverged`; a new one is then not saved. `check_resets`
    measures slice 0 against `resets` of the env's reset states
    (`TubeInfo.reset_ratios`) and warns when it misses more than gamma of them.
    """
    from tubedagger.experiments.tube_diagnosis import DiagnoseSettings, diagnose
    from tubedagger.experiments.tube_figures import write_figures
    from tubedagger.tube.gotube import CoverageWarning
    from tubedagger.tube.io import load_tube, save_tube

    path = Path(path)
    record = source.record(request)
    record.setdefault("variant", request.space)
    chosen = request.space == "auto"  # the source chooses the space (`experiments.auto_tube`): any env space
    dim = None if chosen else space_dim(request.resolved, request.space)
    if path.exists():
        tube, metadata = load_tube(path, expect_env=request.env_name, expect_dim=dim)
        check_stored(path, metadata, record)  # env and dimension: load_tube checked them
        if not metadata.get("converged") and not allow_unconverged:
            raise TubeNotConverged(f"{path}: " + not_converged_message(metadata))
    else:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CoverageWarning)
            built = source.build(request)
        tube, metadata = built.tube, dict(built.metadata)
        _check_built(source, tube, metadata, request, dim)
        metadata.update(variant=request.space, settings=record, settings_hash=settings_hash(record))
        if not metadata["converged"] and not allow_unconverged:
            raise TubeNotConverged(not_converged_message(metadata))
        metadata["warnings"] = list(metadata.get("warnings", [])) + [
            str(w.message) for w in caught if issubclass(w.category, CoverageWarning)]
        save_tube(tube, path, metadata, extras=built.extras)
        write_figures(tube, path, metadata, farthest=built.farthest)
    ratios = None
    if check_resets:
        ratios = diagnose(tube, metadata, request.resolved,
                          DiagnoseSettings(resets=resets, episodes=0, seed=request.seed)).reset_ratios
    return tube, tube_info(metadata, reset_ratios=ratios)


def _check_built(source, tube, metadata: dict, request, dim: int) -> None:
    """ValueError naming what a source's tube lacks: its space's dimension, the counts every reader needs."""
    from tubedagger.tube.tube import ENV_COORDINATES

    name = getattr(source, "name", type(source).__name__)
    if dim is None:  # a source that chooses its space: one of the env's, of that space's dimension
        from tubedagger.tube.tube import SPACE_OF

        if tube.coordinates not in SPACE_OF:
            raise ValueError(f"tube source {name!r} built a tube over {tube.coordinates!r}; allowed: "
                             f"{', '.join(SPACE_OF)}")
        dim = space_dim(request.resolved, SPACE_OF[tube.coordinates])
    if tube.dim != dim:
        raise ValueError(f"tube source {name!r} built a tube of dim {tube.dim}; the {request.space} coordinates of "
                         f"{request.env_name!r} have {dim}")
    if request.space in ENV_COORDINATES and tube.coordinates != ENV_COORDINATES[request.space]:
        raise ValueError(f"tube source {name!r} built a tube over {tube.coordinates!r}; the sweep's variant "
                         f"{request.space!r} compares {ENV_COORDINATES[request.space]!r}")
    missing = [key for key in ("converged", "expert_calls") if key not in metadata]
    if missing:
        raise ValueError(f"tube source {name!r} left {', '.join(missing)} out of its metadata; every tube says "
                         "whether its bound reached its target (converged) and what it cost the expert (expert_calls)")
    metadata.setdefault("env", request.env_name)
    metadata["coordinates"] = tube.coordinates  # the Tube's own name of its space, whatever the source wrote


def ensure_expert_tube(path, resolved, settings, *, horizon: int | None, with_action: bool = False,
                       space: str | None = None, seed: int = 0, action_noise: float = 0.0, sigma: float = 0.0,
                       progress_fn=None, allow_unconverged: bool = False, check_resets: bool = True,
                       resets: int = 1000):
    """`ensure_tube` with the GoTube source of `settings` (a `GoTubeConfig`) for `resolved`'s env: the
    expert's (noisy, with `action_noise` σ > 0) tube over `space` (or "obs" / "obs+action" by `with_action`),
    `horizon` slices (None: the env's episode length)."""
    from tubedagger.experiments.expert_tube import episode_horizon, space_of
    from tubedagger.experiments.tube_sources import GoTubeSource, TubeRequest

    request = TubeRequest(resolved=resolved, space=space_of(with_action, space),
                          horizon=episode_horizon(resolved, horizon), sigma=sigma, seed=seed, progress_fn=progress_fn)
    return ensure_tube(path, GoTubeSource(settings=settings, action_noise=action_noise), request,
                       allow_unconverged=allow_unconverged, check_resets=check_resets, resets=resets)
