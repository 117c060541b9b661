"""The paper's safety certificate, end to end: the trained novice's tube inside the expert's, slice by slice.

    cert = certify_novice("runs/x/tubes/obs.npz", "runs/x/novices/tube-obs_b0.5-0.8_seed0")
    cert = certify_run("runs/x")                  # the sweep's best cell with a kept novice
    print(cert.summary())

The novice's tube repeats the expert tube's recorded settings: the same
initial set, horizon, variant, gamma, delta and sample count, with the
novice as deployed (no action noise unless `novice_noise`). Two shapes:

- "expert" (default, `certify_expert_shaped`): the expert tube's centres
  and metrics, radius from N fresh novice trajectories (keys independent of
  the expert tube's samples): the k-th largest of their expert-tube ratios,
  k the binomial order index for (gamma, delta). A valid novice tube by the
  same order argument as the expert's; it lies in the expert's iff that
  quantile is <= 1.
- "own": the novice's own GoTube tube through the one expert-to-tube path
  (`experiments.tube_store.ensure_tube`, same seed, so the same reset
  keys), its own PCA shape. Its joint radius is relative to its own
  per-step spread, so a near-perfect imitator fails as often as not (slice
  0, from the same starts, is contained only if the novice's relative
  spread is nowhere larger than the expert's): see BENCHMARKS-HISTORY.md.

Containment is then decided exactly per slice (`tube.containment.certify`).

What the certificate carries. If every novice slice s lies inside expert
slice s, the novice tube's own statement carries over to the expert tube:
for a joint order-statistics tube, a fresh novice trajectory from the
initial set lies in every expert slice at once with probability >= 1 -
gamma_N, at confidence 1 - delta_N (from the N_N novice trajectories that
were sampled; containment itself is exact geometry, not sampled). The
expert-shaped tube states the confidence of its binomial order index. The
expert tube's statement (a fresh expert trajectory lies in every expert
slice with probability >= 1 - gamma_E, at confidence 1 - delta_E) says the
outer tube is the expert's; both statements hold together at confidence
>= 1 - delta_N - delta_E (a union bound, which needs no independence: the
novice's samples come from a key stream of their own, `NOVICE_STREAM`, but
both tubes are claims about the same reset distribution). A per-step tube carries only the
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

from tubedagger.experiments.cells import NOVICES
from tubedagger.io_utils import atomic_directory
from tubedagger.tube.config import start_words

CERTIFICATES = "certificate"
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
    """The first slice not contained (`contained` False there), or None."""
    first_step_violation: int | None = None
    """Expert-shaped joint tubes: the first slice whose own per-step quantile of the novice ratios exceeds 1
    (where a per-step certificate would fail first), or None; it can come later than `first_violation`,
    because the joint radius is larger at every slice."""
    certified: bool
    """Every slice contained."""
    probability: float | None
    """The joint probability the certificate carries (1 - gamma_N, or the union bound), or None (Lipschitz)."""
    confidence: float | None
    """The confidence of both tubes' statements together (>= 1 - delta_N - delta_E), or None."""
    statement: str
    """What the certificate says, in words: exactly what was sampled and what follows."""
    carries: str = ""
    """What it carries (or would, had it held): the probability statement alone."""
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
                "first_step_violation": self.first_step_violation,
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


def check_recorded_starts(novice_meta: dict, expert_meta: dict, novice_horizon: int, expert_horizon: int) -> None:
    """`check_compatible` for two tube files that may record less (`tubedagger tube certify`): the horizons must
    match, and where both files record an initial set, so must it (and its sphere or ball)."""
    if novice_horizon != expert_horizon:
        raise ValueError(f"the imitator tube has horizon {novice_horizon} but the expert tube {expert_horizon}; "
                         "allowed: tubes over the same horizon")
    if novice_meta.get("initial_set") is not None and expert_meta.get("initial_set") is not None:
        check_compatible({**novice_meta, **{k: expert_meta.get(k) for k in ("env", "variant", "coordinates")}},
                         expert_meta, novice_horizon, expert_horizon)


def _confidence_words(confidence: float) -> str:
    """A confidence in words that never round to 1 (`tube.order.confidence_words`)."""
    from tubedagger.tube.order import confidence_words

    return confidence_words(1.0 - confidence)


def _statement_of(meta: dict, horizon: int) -> tuple[float | None, float | None, str]:
    """(probability, confidence, words) of one tube's statement."""
    if meta.get("bound") == "lipschitz":
        return None, None, "GoTube's heuristic Lipschitz coverage, no stated probability"
    gamma = float(meta["gamma"])
    confidence = meta.get("order_confidence")
    if meta.get("order_miss") is not None:  # exact where 1 - miss rounds to 1.0
        confidence = 1.0 - float(meta["order_miss"])
    if confidence is None and meta.get("delta") is not None:
        confidence = 1.0 - float(meta["delta"])
    confidence = None if confidence is None else float(confidence)
    at = f" at confidence {_confidence_words(confidence)}" if confidence is not None else ""
    sampled = (f"{meta.get('samples')} closed-loop trajectories of {horizon} steps from "
               f"{start_words(meta.get('initial_set'))} (seed {meta.get('seed')})")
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
    starts = start_words(novice_meta.get("initial_set"))
    if p_n is None:
        carries = "the certificate carries no stated probability (the novice tube is a Lipschitz tube)"
    else:
        words = None if confidence is None else _confidence_words(confidence)
        both = "" if words is None else \
            f"; both statements together at confidence {words if words.startswith('>') else '>= ' + words}"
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
                       confidence=confidence if report.all_contained else None, statement=words, carries=carries,
                       certify_seconds=seconds)


SHAPES = ("expert", "own")
"""How the novice's tube is shaped: "expert" (the expert tube's centres and metrics, radius from the novice's own
fresh samples) or "own" (the novice's own GoTube tube: its own centres, PCA metrics and radius)."""
NOVICE_STREAM = 0x6E6F76
"""fold_in constant of the novice's sample keys ("nov"): independent of the keys the expert tube was built from."""


def novice_ratios(outer, expert_meta: dict, resolved, *, novice_noise: float = 0.0):
    """(N, T) expert-tube ratios of N fresh novice trajectories from the expert tube's initial set.

    N is the expert tube's sample count; the starts come from fold_in(PRNGKey(seed), NOVICE_STREAM), so they
    are independent of the samples that shaped and sized the expert tube (the order argument needs the
    scores i.i.d. given the tube). Ratios > 1 leave the expert slice.
    """
    import jax
    import jax.numpy as jnp

    from tubedagger.experiments.expert_tube import expert_closed_loop
    from tubedagger.tube.gotube import initial_trajectories
    from tubedagger.tube.tube import ratio

    record = expert_meta["settings"]
    system = expert_closed_loop(resolved, horizon=record["horizon"], space=record["variant"],
                                action_noise=float(novice_noise))
    kind = expert_meta["initial_set"]
    radius = float(record["gotube"].get("radius") or 0.1)
    batch = int(record["gotube"].get("batch_size") or 512)
    total = int(expert_meta["samples"])
    steps = jnp.arange(outer.horizon)

    @jax.jit
    def scores(key):
        ys = initial_trajectories(system, kind, radius, key, batch)  # (batch, T, m)
        return jax.vmap(lambda y: jax.vmap(lambda t, x: ratio(outer, t, x))(steps, y))(ys)

    key = jax.random.fold_in(jax.random.PRNGKey(int(record["seed"])), NOVICE_STREAM)
    chunks = [np.asarray(scores(jax.random.fold_in(key, i)), np.float64) for i in range(-(-total // batch))]
    return np.concatenate(chunks)[:total]


def order_index(samples: int, gamma: float, delta: float) -> tuple[int, float]:
    """(k, confidence): the k-th largest of `samples` i.i.d. scores bounds their (1 - gamma)-quantile at
    confidence >= 1 - delta; k is the largest such (the tightest bound), the `tube.order.claim_rank` of the
    expert tubes counted from the top. Too few samples for 1 - delta: k = 1 (the maximum), with its
    confidence 1 - (1 - gamma)^samples."""
    from tubedagger.tube.order import claim_rank

    smallest, miss = claim_rank(samples, gamma, delta)
    return samples - smallest + 1, 1.0 - miss


def certify_expert_shaped(outer, expert_meta: dict, resolved, *, novice_noise: float = 0.0, tol: float = 1e-9):
    """The novice's tube in the expert tube's shape, certified: (Certificate, novice tube, metadata, (T,) q_t).

    With ratios rho_i(t) of N fresh novice trajectories (`novice_ratios`) and k from `order_index(N, gamma,
    delta)` (the expert tube's gamma and delta), the novice tube has the expert's centres and metrics and
    radius q r_t^E: q = the k-th largest of the joint scores max_t rho_i(t) for a joint statement (a fresh
    novice trajectory lies in every slice at once with probability >= 1 - gamma, at confidence >= 1 -
    delta), q_t = the k-th largest of rho_i(t) per step for a per-step one. GoTube's tightness factor mu is
    not applied: the statement holds at q. The tube lies in the expert's iff q <= 1 (per step: q_t <= 1),
    so "the first slice where containment fails" is the first t with q_t > 1.
    """
    import jax.numpy as jnp

    rho = novice_ratios(outer, expert_meta, resolved, novice_noise=novice_noise)  # (N, T)
    gamma, delta = float(expert_meta["gamma"]), float(expert_meta.get("delta") or 1e-3)
    k, confidence = order_index(rho.shape[0], gamma, delta)
    per_step = -np.sort(-rho, axis=0)[k - 1]  # (T,) the k-th largest at each step
    joint_q = float(-np.sort(-rho.max(axis=1))[k - 1])
    joint = expert_meta.get("statement") == "joint"
    scale = np.full(per_step.shape, joint_q) if joint else per_step
    inner = outer.replace(radius=jnp.asarray(np.maximum(scale, 1e-6) * np.asarray(outer.radius, np.float64),
                                             jnp.float32))
    meta = {**{key: expert_meta.get(key) for key in ("env", "variant", "coordinates", "initial_set", "center0",
                                                      "r0", "statement", "gamma", "delta", "seed")},
            "seed": f"{expert_meta.get('seed')}, keys fold_in(PRNGKey(seed), {NOVICE_STREAM:#x}): independent of the "
                    "expert tube's",
            "samples": int(rho.shape[0]), "order_index": k, "order_confidence": confidence, "shape": "expert",
            "bound": "order", "novice_noise": float(novice_noise), "joint_quantile": joint_q,
            "expert_path": str(resolved.path), "expert_hash": resolved.sha256,
            "inside_fraction": float(np.mean(rho.max(axis=1) <= 1.0)),
            "claim": (f"novice tube in the expert tube's shape (centres, metrics); radius = the {k}-th largest of "
                      f"{rho.shape[0]} fresh novice trajectories' expert ratios")}
    cert = certify_tubes(inner, meta, outer, expert_meta, tol=tol)
    leaves = np.flatnonzero(per_step > 1.0 + tol)
    first = int(leaves[0]) if leaves.size else None
    if not cert.certified:
        where = (f"the novice's ratio quantile (the largest but {k - 1} of {rho.shape[0]} sampled trajectories) "
                 f"first exceeds 1 at slice {first} ({per_step[first]:.4g} there)" if first is not None else
                 "no single slice's ratio quantile exceeds 1, but the joint one does")
        cert = dataclasses.replace(cert, first_step_violation=first,
                                   statement=(f"No certificate: {where}; the joint quantile is {joint_q:.4g} > 1 "
                                              f"({100 * meta['inside_fraction']:.1f}% of the {rho.shape[0]} sampled "
                                              f"novice trajectories lie in every expert slice). Had it held, "
                                              f"{cert.carries}."))
    return cert, inner, meta, per_step


@dataclasses.dataclass(frozen=True)
class _Inputs:
    """What a certificate is computed from, every part checked (`_checked_inputs`) before anything is written."""

    expert_path: Path
    outer: object  # the expert's Tube
    expert_meta: dict
    record: dict  # the expert tube's settings record (`ensure_tube`'s)
    resolved: object  # the novice as `expert_tube.ResolvedExpert`
    novice: Path


def _checked_inputs(expert_tube: str | Path, novice: str | Path, *, shape: str, env: str | None = None) -> _Inputs:
    """Load and check the expert tube and the novice; ValueError (one line naming the file and what is allowed)
    for a bad shape, a missing or corrupt tube, a tube without settings (from recordings, an ODE system's), a
    tube of another env than `env` (the run's; None: any), or a corrupt novice or one for another env."""
    from tubedagger.experiments.expert_tube import resolve_expert
    from tubedagger.tube.io import load_tube

    if shape not in SHAPES:
        raise ValueError(f"shape = {shape!r}; allowed: {', '.join(SHAPES)}")
    expert_path = Path(expert_tube)
    outer, expert_meta = load_tube(expert_path)  # TubeFileError (a ValueError) when missing or corrupt
    record = expert_meta.get("settings")
    if not isinstance(record, dict) or "gotube" not in record:
        raise ValueError(f"{expert_path} records no GoTube settings (not an expert tube of `tubedagger tube compute "
                         "--expert` or of a sweep's gotube source: e.g. a tube from recordings); allowed: a tube built "
                         "from an expert checkpoint, whose settings the novice's repeats")
    tube_envs = {record.get("env"), expert_meta.get("env")} - {None}
    if env is not None and tube_envs != {env}:
        raise ValueError(f"{expert_path} is a tube for env {', '.join(map(repr, sorted(tube_envs))) or 'None'}, but "
                         f"the run is on {env!r}; allowed: the run's own expert tube, for {env!r}")
    # A corrupt checkpoint or one for another env: ValueError naming the file (or both envs).
    resolved = resolve_expert(record["env"], Path(novice))
    return _Inputs(expert_path, outer, expert_meta, record, resolved, Path(novice))


def certify_novice(expert_tube: str | Path, novice: str | Path, *, novice_tube: str | Path | None = None,
                   tol: float = 1e-9, allow_unconverged: bool = False, novice_noise: float = 0.0,
                   shape: str = "expert", env: str | None = None) -> Certificate:
    """Build (or verify, if stored) the novice checkpoint's tube with the expert tube's settings; certify.

    Args:
      expert_tube: the expert's tube file; its metadata's `settings` record is what the novice tube repeats.
      novice: a policy checkpoint in the expert format (`loop.novice.novice_expert`, saved with
        `experts.save_expert`) for the expert tube's env; another env's is a ValueError naming both.
      novice_noise: σ of the noise on the novice's executed actions in its tube's rollouts; 0 (default):
        the novice as deployed, deterministic. The expert tube's own action noise (a noisy-expert tube, the
        states the loop's supervisor visits) is a property of the expert's system, not a tube setting, so it
        is not copied.
      shape: "expert" (default; `certify_expert_shaped`: the expert tube's centres and metrics, the radius
        from N fresh novice trajectories) or "own" (the novice's own GoTube tube through `ensure_tube`, its own
        PCA shape: with a joint tube its one radius is relative to its own per-step spread, so even slice 0,
        from the same starts, is contained only when the novice's relative spread is nowhere wider).
      novice_tube: where the novice tube goes (default: <novice>_tube.npz beside the novice checkpoint
        folder, not inside it: the checkpoint's hash covers its files); for "own" a stored one is verified
        against the settings and reused, for "expert" it is written (overwriting a previous one of this shape).
      env: the env the expert tube must be for (a run folder's); None accepts the tube's own.

    Raises ValueError, before anything is written, for an expert tube without a settings record (not built
    through `ensure_tube`), one for another env than `env`, or a novice that is corrupt or for another env;
    and for tubes with different initial sets, horizons or variants.
    """
    return _certify(_checked_inputs(expert_tube, novice, shape=shape, env=env), novice_tube=novice_tube, tol=tol,
                    allow_unconverged=allow_unconverged, novice_noise=novice_noise, shape=shape)


def _certify(inputs: _Inputs, *, novice_tube: str | Path | None, tol: float, allow_unconverged: bool,
             novice_noise: float, shape: str) -> Certificate:
    """`certify_novice` on checked inputs."""
    from tubedagger.experiments.tube_store import ensure_expert_tube
    from tubedagger.tube.gotube import GoTubeConfig
    from tubedagger.tube.io import load_tube

    outer, expert_meta, record, resolved = inputs.outer, inputs.expert_meta, inputs.record, inputs.resolved
    novice, expert_path = inputs.novice, inputs.expert_path
    path = Path(novice_tube) if novice_tube is not None else novice.parent / f"{novice.name}_tube.npz"
    start = time.perf_counter()
    if shape == "expert":
        from tubedagger.tube.io import save_tube

        cert, inner, meta, per_step = certify_expert_shaped(outer, expert_meta, resolved, novice_noise=novice_noise,
                                                            tol=tol)
        save_tube(inner, path, meta, overwrite=True, extras={"novice_max_ratio": per_step})
        return dataclasses.replace(cert, novice_tube=path, expert_tube=expert_path, novice=novice,
                                   build_seconds=time.perf_counter() - start - cert.certify_seconds)
    inner, _ = ensure_expert_tube(path, resolved, GoTubeConfig(**record["gotube"]), space=record["variant"],
                                  horizon=record["horizon"], seed=record["seed"], action_noise=float(novice_noise),
                                  allow_unconverged=allow_unconverged, check_resets=False)
    build = time.perf_counter() - start
    _, novice_meta = load_tube(path)
    cert = certify_tubes(inner, novice_meta, outer, expert_meta, tol=tol)
    return dataclasses.replace(cert, novice_tube=path, expert_tube=expert_path, novice=novice,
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


def _cell_env(run_dir: Path, cell: str) -> str:
    """The env the run folder's results store names for cell label `cell`; ValueError without a store or a row."""
    from tubedagger.experiments.cells import find_cells
    from tubedagger.experiments.store import ResultsStore, StoreError

    try:
        table = ResultsStore(run_dir).cell_table()
    except StoreError as error:
        raise ValueError(f"{error}; allowed: a run folder of `tubedagger sweep`, `demo` or `host-run`") from error
    try:
        envs = sorted(set(find_cells(table, cell)["env"].astype(str))) if "label" in table else []
    except ValueError:  # no such label
        envs = []
    if len(envs) != 1:
        raise ValueError(f"cell {cell!r} has {'no results' if not envs else 'rows of several envs'} in the store of "
                         f"{run_dir}; allowed: a cell of that run")
    return envs[0]


def certify_run(run_dir: str | Path, *, cell: str | None = None, tol: float = 1e-9, overwrite: bool = False,
                allow_unconverged: bool = False, shape: str = "expert") -> Certificate:
    """Certify a run folder's best cell (or `cell`, a label under RUN_DIR/novices/) against its expert tube.

    Writes RUN_DIR/certificate/<label>/novice_tube.npz and certificate.json (with its `provenance`); an
    existing certificate is refused unless `overwrite` (then the novice tube is rebuilt too). Everything is
    checked before a folder is made: the store, the cell, the tube's kind, settings and env (the run's), and
    the novice; a refusal (ValueError, FileExistsError) writes nothing, and a failure later leaves nothing.
    """
    from tubedagger.provenance import provenance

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
    if (out / "certificate.json").exists() and not overwrite:
        raise FileExistsError(f"{out / 'certificate.json'} exists ({_existing_verdict(out)}); pass --overwrite "
                              "to certify again")
    expert_tube = run_dir / "tubes" / f"{variant.replace('+', '-')}.npz"
    inputs = _checked_inputs(expert_tube, run_dir / NOVICES / cell, shape=shape, env=_cell_env(run_dir, cell))
    # Built in a hidden sibling folder and renamed into place: a failure leaves no folder behind (nor the
    # certificate/ folder made for it), and an earlier certificate stays until the new one is complete.
    made_parent = not out.parent.exists()
    try:
        with atomic_directory(out, overwrite=overwrite) as staging:
            cert = _certify(inputs, novice_tube=staging / "novice_tube.npz", tol=tol,
                            allow_unconverged=allow_unconverged, novice_noise=0.0, shape=shape)
            cert = dataclasses.replace(cert, novice_tube=out / "novice_tube.npz")
            record = {"cell": cell, **cert.to_dict(), "provenance": provenance()}
            (staging / "certificate.json").write_text(json.dumps(record, indent=2, sort_keys=True,
                                                                 allow_nan=False) + "\n")
    except BaseException:
        if made_parent and out.parent.is_dir() and not any(out.parent.iterdir()):
            out.parent.rmdir()
        raise
    return cert


def _existing_verdict(out: Path) -> str:
    """The stored certificate's verdict in a few words, for the refusal to overwrite it."""
    try:
        stored = json.loads((out / "certificate.json").read_text())
        return ("certified" if stored.get("certified") else "not certified") + f": {stored.get('statement', '')}"
    except (OSError, ValueError):
        return "unreadable"


__all__ = ["Certificate", "best_cell", "certify_novice", "certify_run", "certify_tubes", "check_compatible",
           "check_recorded_starts"]
