"""The paper's safety certificate, end to end: the trained novice's tube inside the expert's, slice by slice.

    cert = certify_novice("runs/x/tubes/obs.npz", "runs/x/novices/tube-obs_b0.5-0.8_seed0")
    cert = certify_run("runs/x")                  # the sweep's best cell with a kept novice
    print(cert.summary())

The novice's tube is built through the one expert-to-tube path
(`experiments.expert_tube.ensure_tube`) with the expert tube's own recorded
settings: the same GoTube settings, initial set, horizon, variant, seed
and action noise, so it starts from the same initial set (for `reset`,
the same reset keys). Containment is then decided exactly per slice
(`tube.containment.certify`).

What the certificate carries. If every novice slice s lies inside expert
slice s, the novice tube's own statement carries over to the expert tube:
for a joint order-statistics tube, a fresh novice trajectory from the
initial set lies in every expert slice at once with probability >= 1 -
gamma_N, at confidence 1 - delta_N (from the N_N novice trajectories that
were sampled; containment itself is exact geometry, not sampled). The
expert tube's statement (a fresh expert trajectory lies in every expert
slice with probability >= 1 - gamma_E, at confidence 1 - delta_E) says the
outer tube is the expert's; both statements hold together at confidence
>= 1 - delta_N - delta_E (a union bound: the two sample sets share their
reset keys and are not independent). A per-step tube carries only the
union bound 1 - T gamma jointly; a Lipschitz tube carries no stated
probability. Nothing is claimed for starts outside the initial set, for
steps past the horizon, or for the novice under other noise.

A run folder certifies the best cell that kept its novice (`SweepConfig.novice`):
RUN_DIR/novices/<cell label>/ is its checkpoint; the result goes to
RUN_DIR/certificate/<cell label>/ (novice_tube.npz, certificate.json).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from tubedagger.io_utils import atomic_output

NOVICES = "novices"
CERTIFICATES = "certificate"
START_WORDS = {"sphere": "the sphere around the nominal start", "ball": "the ball around the nominal start",
               "reset": "the env's reset distribution"}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Certificate:
    """The outcome of certifying a novice tube against an expert tube."""

    steps: int
    """T, slices checked."""
    contained: np.ndarray
    """(T,) bool, novice slice s inside expert slice s."""
    margin: np.ndarray
    """(T,) 1 - max over the novice slice of the expert ratio (> 0 inside, < 0 crossing)."""
    first_violation: int | None
    """The first slice not contained, or None."""
    certified: bool
    """Every slice contained."""
    probability: float | None
    """The joint probability the certificate carries (1 - gamma_N, or the union bound), or None (Lipschitz)."""
    confidence: float | None
    """The confidence of both tubes' statements together (>= 1 - delta_N - delta_E), or None."""
    statement: str
    """What the certificate says, in words: exactly what was sampled and what follows."""
    novice_tube: Path | None = None
    expert_tube: Path | None = None
    novice: Path | None = None
    build_seconds: float = 0.0
    """Wall time to build (or load) the novice's tube."""
    certify_seconds: float = 0.0
    """Wall time of the exact containment test over all T slices."""

    def summary(self) -> str:
        status = ("certified: every slice contained" if self.certified
                  else f"NOT certified: slice {self.first_violation} is the first not contained")
        return (f"{self.steps} slices checked, {int(self.contained.sum())} contained, smallest margin "
                f"{float(self.margin.min()):+.4g} at slice {int(self.margin.argmin())}; {status}. {self.statement}")

    def to_dict(self) -> dict:
        return {"steps": self.steps, "certified": self.certified, "first_violation": self.first_violation,
                "contained_slices": int(self.contained.sum()), "min_margin": float(self.margin.min()),
                "min_margin_slice": int(self.margin.argmin()), "probability": self.probability,
                "confidence": self.confidence, "statement": self.statement,
                "novice_tube": str(self.novice_tube) if self.novice_tube else None,
                "expert_tube": str(self.expert_tube) if self.expert_tube else None,
                "novice": str(self.novice) if self.novice else None,
                "build_seconds": round(self.build_seconds, 3), "certify_seconds": round(self.certify_seconds, 3)}


def check_compatible(novice_meta: dict, expert_meta: dict, novice_horizon: int, expert_horizon: int) -> None:
    """Raise ValueError unless the two tubes start from the same initial set over the same horizon and space."""
    if novice_horizon != expert_horizon:
        raise ValueError(f"the novice tube has horizon {novice_horizon} but the expert tube {expert_horizon}; "
                         "allowed: tubes over the same horizon (build the novice's with the expert tube's settings)")
    for key, what in (("env", "env"), ("variant", "variant"), ("coordinates", "coordinates")):
        if novice_meta.get(key) != expert_meta.get(key):
            raise ValueError(f"the novice tube's {what} is {novice_meta.get(key)!r} but the expert tube's "
                             f"{expert_meta.get(key)!r}; allowed: the same {what}")
    sets = novice_meta.get("initial_set"), expert_meta.get("initial_set")
    if sets[0] != sets[1]:
        raise ValueError(f"the novice tube starts from initial set {sets[0]!r} but the expert tube from {sets[1]!r}; "
                         "allowed: the same initial set (a certificate compares trajectories from the same starts)")
    if sets[0] in ("sphere", "ball"):
        for key in ("center0", "r0"):
            a, b = novice_meta.get(key), expert_meta.get(key)
            if a is None or b is None or not np.allclose(np.asarray(a, float), np.asarray(b, float), rtol=0, atol=1e-9):
                raise ValueError(f"the novice tube's {key} is {a!r} but the expert tube's {b!r}; allowed: the same "
                                 f"{sets[0]} of initial states")


def _statement_of(meta: dict, horizon: int) -> tuple[float | None, float | None, str]:
    """(probability, confidence, words) of one tube's statement."""
    if meta.get("bound") == "lipschitz":
        return None, None, "GoTube's heuristic Lipschitz coverage, no stated probability"
    gamma = float(meta["gamma"])
    confidence = meta.get("order_confidence")
    if confidence is None and meta.get("delta") is not None:
        confidence = 1.0 - float(meta["delta"])
    confidence = None if confidence is None else float(confidence)
    at = f" at confidence {confidence:.6g}" if confidence is not None else ""
    sampled = (f"{meta.get('samples')} closed-loop trajectories of {horizon} steps from "
               f"{START_WORDS.get(meta.get('initial_set'), meta.get('initial_set'))} (seed {meta.get('seed')})")
    if meta.get("statement") == "joint":
        return 1.0 - gamma, confidence, f"in every slice at once with probability >= {1 - gamma:.4g}{at}, from {sampled}"
    union = max(0.0, 1.0 - horizon * gamma)
    return union, confidence, (f"per step with probability >= {1 - gamma:.4g}{at}, jointly only the union bound "
                               f"1 - T gamma = {union:.4g}, from {sampled}")


def certify_tubes(novice_tube, novice_meta: dict, expert_tube, expert_meta: dict, *, tol: float = 1e-9) -> Certificate:
    """Decide containment slice by slice and state what it carries (see the module docstring)."""
    from tubedagger.tube.containment import certify

    check_compatible(novice_meta, expert_meta, novice_tube.horizon, expert_tube.horizon)
    start = time.perf_counter()
    report = certify(novice_tube, expert_tube, tol=tol)
    seconds = time.perf_counter() - start
    horizon = novice_tube.horizon
    p_n, c_n, novice_words = _statement_of(novice_meta, horizon)
    _, c_e, expert_words = _statement_of(expert_meta, horizon)
    confidence = None if c_n is None or c_e is None else max(0.0, c_n + c_e - 1.0)
    starts = START_WORDS.get(novice_meta.get("initial_set"), novice_meta.get("initial_set"))
    if p_n is None:
        carries = "the certificate carries no stated probability (the novice tube is a Lipschitz tube)"
    else:
        both = f"; both statements together at confidence >= {confidence:.6g}" if confidence is not None else ""
        carries = (f"a fresh novice trajectory from {starts} lies in every expert slice 0..{horizon - 1} with joint "
                   f"probability >= {p_n:.4g} (novice tube: {novice_words}; expert tube: a fresh expert trajectory "
                   f"lies {expert_words}{both}). Nothing is claimed outside that initial set or past step "
                   f"{horizon - 1}")
    if report.all_contained:
        words = f"Certificate: {carries}."
    else:
        words = (f"No certificate: novice slice {report.first_violation} is not inside expert slice "
                 f"{report.first_violation}; had every slice been contained, {carries}.")
    return Certificate(steps=horizon, contained=report.contained, margin=report.margin,
                       first_violation=report.first_violation, certified=report.all_contained,
                       probability=p_n if report.all_contained else None,
                       confidence=confidence if report.all_contained else None, statement=words,
                       certify_seconds=seconds)


def certify_novice(expert_tube: str | Path, novice: str | Path, *, novice_tube: str | Path | None = None,
                   tol: float = 1e-9, allow_unconverged: bool = False, novice_noise: float = 0.0) -> Certificate:
    """Build (or verify, if stored) the novice checkpoint's tube with the expert tube's settings; certify.

    Args:
      expert_tube: the expert's tube file; its metadata's `settings` record is what the novice tube repeats.
      novice: a policy checkpoint in the expert format (`loop.novice.novice_expert`, saved with
        `experts.save_expert`) for the expert tube's env; another env's is a ValueError naming both.
      novice_noise: σ of the noise on the novice's executed actions in its tube's rollouts; 0 (default):
        the novice as deployed, deterministic. The expert tube's own action noise (a noisy-expert tube, the
        states the loop's supervisor visits) is a property of the expert's system, not a tube setting, so it
        is not copied.
      novice_tube: where the novice tube goes (default: <novice>_tube.npz beside the novice checkpoint
        folder, not inside it: the checkpoint's hash covers its files); a stored one is verified against
        the settings and reused.

    Raises ValueError for tubes with different initial sets, horizons or variants, an expert tube
    without a settings record (not built through `ensure_tube`), or a novice for another env.
    """
    from tubedagger.experiments.expert_tube import ensure_tube, resolve_expert
    from tubedagger.tube.gotube import GoTubeConfig
    from tubedagger.tube.io import load_tube

    expert_path = Path(expert_tube)
    outer, expert_meta = load_tube(expert_path)
    record = expert_meta.get("settings")
    if not isinstance(record, dict) or "gotube" not in record:
        raise ValueError(f"{expert_path} records no settings (not an expert tube of `tubedagger tube compute --expert` "
                         "or a sweep); allowed: a tube built from an expert checkpoint, whose settings the novice's repeats")
    env_name = record["env"]
    resolved = resolve_expert(env_name, Path(novice))  # a checkpoint for another env: ValueError naming both
    novice = Path(novice)
    path = Path(novice_tube) if novice_tube is not None else novice.parent / f"{novice.name}_tube.npz"
    start = time.perf_counter()
    inner, _ = ensure_tube(path, resolved, GoTubeConfig(**record["gotube"]), with_action=record["variant"] != "obs",
                           horizon=record["horizon"], seed=record["seed"], allow_unconverged=allow_unconverged,
                           check_resets=False, action_noise=float(novice_noise))
    build = time.perf_counter() - start
    _, novice_meta = load_tube(path)
    cert = certify_tubes(inner, novice_meta, outer, expert_meta, tol=tol)
    return dataclasses.replace(cert, novice_tube=path, expert_tube=expert_path, novice=Path(novice),
                               build_seconds=build)


def best_cell(run_dir: str | Path) -> tuple[str, str]:
    """(label, variant) of the run folder's best cell with a kept novice: the highest run/best_eval_reward
    (ties: the first label in order). ValueError when no cell kept its novice."""
    from tubedagger.experiments.store import ResultsStore

    run_dir = Path(run_dir)
    folder = run_dir / NOVICES
    kept = sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []
    if not kept:
        raise ValueError(f"{run_dir} has no kept novices ({folder} is missing or empty); allowed: a sweep run with "
                         "novice = \"final\" or \"best\" in its config")
    frame = ResultsStore(run_dir).read()
    frame = frame[frame["label"].isin(kept)]
    if frame.empty:
        raise ValueError(f"{run_dir}: none of the kept novices {kept} has results in the store")
    per_cell = frame.groupby("label").agg(reward=("run/best_eval_reward", "first"), variant=("variant", "first"))
    per_cell = per_cell.sort_index().sort_values("reward", ascending=False, kind="stable")
    label = str(per_cell.index[0])
    return label, str(per_cell["variant"].iloc[0])


def certify_run(run_dir: str | Path, *, cell: str | None = None, tol: float = 1e-9, overwrite: bool = False,
                allow_unconverged: bool = False) -> Certificate:
    """Certify a run folder's best cell (or `cell`, a label under RUN_DIR/novices/) against its expert tube.

    Writes RUN_DIR/certificate/<label>/novice_tube.npz and certificate.json; an existing certificate
    is refused unless `overwrite` (then the novice tube is rebuilt too).
    """
    import shutil

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ValueError(f"no run folder at {run_dir}")
    if cell is None:
        cell, variant = best_cell(run_dir)
    else:
        novice_dir = run_dir / NOVICES / cell
        if not novice_dir.is_dir():
            have = sorted(p.name for p in (run_dir / NOVICES).iterdir()) if (run_dir / NOVICES).is_dir() else []
            raise ValueError(f"cell {cell!r} kept no novice in {run_dir / NOVICES}; allowed: {', '.join(have) or 'none'}")
        variant = "obs+action" if cell.split("_")[0].endswith("obs+action") else "obs"
    out = run_dir / CERTIFICATES / cell
    if (out / "certificate.json").exists():
        if not overwrite:
            raise FileExistsError(f"{out / 'certificate.json'} exists; pass --overwrite to certify again")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    expert_tube = run_dir / "tubes" / f"{variant.replace('+', '-')}.npz"
    cert = certify_novice(expert_tube, run_dir / NOVICES / cell, novice_tube=out / "novice_tube.npz", tol=tol,
                          allow_unconverged=allow_unconverged)
    with atomic_output(out / "certificate.json") as tmp:
        Path(tmp).write_text(json.dumps({"cell": cell, **cert.to_dict()}, indent=2, sort_keys=True,
                                        allow_nan=False) + "\n")
    return cert


__all__ = ["Certificate", "best_cell", "certify_novice", "certify_run", "certify_tubes", "check_compatible"]
