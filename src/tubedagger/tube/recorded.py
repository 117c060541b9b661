"""Reach-tubes from recorded trajectories (as the paper built its nav2d tube from evaluation rollouts).

Recordings file (.npz, no pickle; `save_recordings` writes it, `load_recordings` checks it):

| array | shape | meaning |
|---|---|---|
| obs | (N, T, m) float | the observation at each step of N episodes of up to T steps |
| alive | (N, T) 0/1, optional | 1 for the steps of the episode: a prefix of ones (alive[:, 0] = 1); default all ones |
| actions | (N, T, a) float, optional | the action taken at each step, in the env's units |
| action_low, action_high | (a,) float, with actions | the env's action bounds (for obs+action tubes, in [-1, 1] units) |
| rewards | (N, T) float, optional | per-step rewards |
| state | (N, T, n) float, optional | the env's physical state at each step (`host-collect --state-fn`), for tubes over the state |
| metadata_json | 0-d str, optional | {"format": "tubedagger-recordings", "format_version": 1, "env": ..., "dt": ..., ...} |

The tube (`recorded_tube`) treats the N episodes as i.i.d. draws from the
distribution they were recorded from: their start states, the expert, the
env's noise. The first `probe` episodes fix the centre (their mean), the
metric (their PCA ellipsoid, or a ball) and, for the joint statement, the
per-step scale (the probe's (1 − γ)-quantile of each step's distance); the
other N' episodes are counted, independent of those, as
`tube.gotube.compute_tube` counts fresh batches. An episode that ended
before T holds its last observation (as env closed loops hold a finished
episode). With radii from the counted episodes' order statistic that the
claim needs (`quantile` "claim": the k-th smallest, `tube.order`; "max":
the largest), times μ:

* "joint": P(a fresh trajectory from the recorded start distribution lies in
  every slice) >= 1 − γ, at confidence 1 − P(Binomial(N', 1 − γ) >= k);
* "per-step": the same for each step t on its own.

That is all the statement says: nothing about start states the recordings
did not come from, nor about another expert. The order-statistics bound
needs no more than i.i.d. episodes; N' >= log δ / log(1 − γ) reaches
confidence 1 − δ, fewer episodes give a tube whose metadata says the
confidence reached (converged: false, with a CoverageWarning).

The tube is over the observations (`space` "obs", optionally with the
actions: `with_action`) or over the recorded physical states (`space`
"state", `Tube.coordinates` "state": what the tube gate compares where the
driver gives it the state, `host-run --state-fn`).

The metadata's `expert_calls` is what the tube cost the expert: one call per
recorded live step (all N episodes, probe included), paid when the
recordings were made (`host-collect`), as a compiled tube's counts its
rollouts' steps.

`minari_recordings` reads a Minari dataset (optional extra `minari`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from tubedagger.io_utils import atomic_output, file_header, read_npz
from tubedagger.tube import order
from tubedagger.tube.config import QUANTILES, start_words
from tubedagger.tube.gotube import CoverageWarning, calibrated_scale, host_distances, order_radius, pca_metric
from tubedagger.tube.tube import ENV_COORDINATES, Tube

FORMAT = "tubedagger-recordings"
FORMAT_VERSION = 1
STATEMENTS = ("joint", "per-step")
METRICS = ("pca", "ball")
SPACES = ("obs", "state")
"""What a recorded tube can be over: the observations (with `with_action`, observation + action) or the states."""
SPACE_WORDS = {"obs": "the observations", "obs+action": "observations + actions (in [-1, 1] units)",
               "state": "the physical states"}
"""A recorded tube's space (its metadata's "coordinates") in the words of its claim."""


class RecordingsError(ValueError):
    """A recordings file whose arrays are missing, of the wrong shape, or inconsistent."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Recordings:
    """N recorded episodes of up to T steps (see the module docstring for the file layout)."""

    obs: np.ndarray
    """(N, T, m) float32."""
    alive: np.ndarray
    """(N, T) float32 0/1, a prefix of ones per episode."""
    actions: np.ndarray | None = None
    """(N, T, a) float32, env units."""
    action_low: np.ndarray | None = None
    action_high: np.ndarray | None = None
    rewards: np.ndarray | None = None
    """(N, T) float32."""
    state: np.ndarray | None = None
    """(N, T, n) float64 the env's physical state at each step (0 after an episode's end), or None."""
    metadata: dict = dataclasses.field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return int(self.obs.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.obs.shape[1])

    def returns(self) -> np.ndarray:
        """(N,) the episodes' returns (rewards summed over their live steps)."""
        if self.rewards is None:
            raise RecordingsError("these recordings have no rewards array")
        return np.sum(self.rewards * self.alive, axis=1)


def _check(obs, alive, actions, low, high, rewards, where: str, state=None) -> None:
    def bad(name, shape, expected):
        raise RecordingsError(f"{where}: array {name!r} has shape {shape}; expected {expected}")

    if obs.ndim != 3 or 0 in obs.shape:
        bad("obs", obs.shape, "(N, T, m) with N, T, m >= 1")
    n, t, _ = obs.shape
    if alive.shape != (n, t):
        bad("alive", alive.shape, f"(N, T) = {(n, t)}")
    if not np.all((alive == 0) | (alive == 1)):
        raise RecordingsError(f"{where}: array 'alive' has values other than 0 and 1")
    if not np.all(alive[:, 0] == 1) or np.any(np.diff(alive, axis=1) > 0):
        raise RecordingsError(f"{where}: array 'alive' must be a prefix of ones per episode (alive[:, 0] = 1, never "
                              "0 then 1)")
    if not np.all(np.isfinite(obs[alive > 0])):
        raise RecordingsError(f"{where}: array 'obs' has NaN or inf at live steps")
    if actions is not None:
        if actions.ndim != 3 or actions.shape[:2] != (n, t):
            bad("actions", actions.shape, f"(N, T, a) with (N, T) = {(n, t)}")
        a = actions.shape[2]
        for name, value in (("action_low", low), ("action_high", high)):
            if value is not None and value.shape != (a,):
                bad(name, value.shape, f"({a},), the action size")
        if (low is None) != (high is None):
            raise RecordingsError(f"{where}: give both 'action_low' and 'action_high' or neither")
        if low is not None and not np.all(low < high):
            raise RecordingsError(f"{where}: action_low must be < action_high in every dimension")
    elif low is not None or high is not None:
        raise RecordingsError(f"{where}: 'action_low'/'action_high' without an 'actions' array")
    if rewards is not None and rewards.shape != (n, t):
        bad("rewards", rewards.shape, f"(N, T) = {(n, t)}")
    if state is not None:
        if state.ndim != 3 or state.shape[:2] != (n, t) or state.shape[2] == 0:
            bad("state", state.shape, f"(N, T, n) with (N, T) = {(n, t)} and n >= 1")
        if not np.all(np.isfinite(state[alive > 0])):
            raise RecordingsError(f"{where}: array 'state' has NaN or inf at live steps")


def make_recordings(*, obs, alive=None, actions=None, action_low=None, action_high=None, rewards=None,
                    state=None, metadata: dict | None = None, where: str = "recordings") -> Recordings:
    """Checked `Recordings` from arrays (RecordingsError naming the array and the expected shape).

    `state` (N, T, n) stays float64: a physical state may hold large root positions next to small angles.
    """
    def numbers(name, value, dtype):
        value = np.asarray(value)
        if value.dtype.kind not in "biuf":  # strings, objects, complex numbers: no float cast is right
            raise RecordingsError(f"{where}: array {name!r} has dtype {value.dtype}; expected real numbers")
        return value.astype(dtype)

    obs = numbers("obs", obs, np.float32)
    alive = np.ones(obs.shape[:2], np.float32) if alive is None else numbers("alive", alive, np.float32)
    arrays = [None if x is None else numbers(name, x, np.float32) for name, x in
              (("actions", actions), ("action_low", action_low), ("action_high", action_high), ("rewards", rewards))]
    state = None if state is None else numbers("state", state, np.float64)
    _check(obs, alive, *arrays, where=where, state=state)
    return Recordings(obs=obs, alive=alive, actions=arrays[0], action_low=arrays[1], action_high=arrays[2],
                      rewards=arrays[3], state=state, metadata=dict(metadata or {}))


def save_recordings(rec: Recordings, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write `rec` atomically to `path` (.npz); an existing file raises FileExistsError unless `overwrite`."""
    meta = {**rec.metadata, **file_header(FORMAT, FORMAT_VERSION)}
    arrays = {"obs": rec.obs, "alive": rec.alive, "metadata_json": np.array(json.dumps(meta), dtype=np.str_)}
    for name in ("actions", "action_low", "action_high", "rewards", "state"):
        if getattr(rec, name) is not None:
            arrays[name] = getattr(rec, name)
    path = Path(path)
    with atomic_output(path, overwrite=overwrite) as tmp:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)
    return path


def load_recordings(path: str | Path) -> Recordings:
    """Read and check a recordings file; RecordingsError (a ValueError) naming the missing or bad array."""
    path = Path(path)
    if not path.is_file():
        raise RecordingsError(f"no recordings file at {path}")
    data = read_npz(path, error=RecordingsError, what="recordings .npz file")
    if "obs" not in data:
        raise RecordingsError(f"{path} has no array 'obs' (expected shape (N, T, m)); it holds "
                              f"{sorted(data) or 'nothing'}")
    meta = {}
    if "metadata_json" in data:
        try:
            meta = json.loads(str(data["metadata_json"]))
        except json.JSONDecodeError as error:
            raise RecordingsError(f"{path}: metadata_json is not JSON ({error})") from None
        if not isinstance(meta, dict):
            raise RecordingsError(f"{path}: metadata_json is a {type(meta).__name__}; expected an object")
        for key in ("format", "format_version", "package_version"):
            meta.pop(key, None)
    return make_recordings(obs=data["obs"], alive=data.get("alive"), actions=data.get("actions"),
                           action_low=data.get("action_low"), action_high=data.get("action_high"),
                           rewards=data.get("rewards"), state=data.get("state"), metadata=meta, where=str(path))


MINARI_PREFIX = "minari:"


def read_recordings(source: str | Path) -> Recordings:
    """A recordings .npz file, or "minari:DATASET_ID" (a local Minari dataset, `minari_recordings`)."""
    text = str(source)
    return minari_recordings(text[len(MINARI_PREFIX):]) if text.startswith(MINARI_PREFIX) else load_recordings(text)


def minari_recordings(dataset_id: str, *, horizon: int | None = None) -> Recordings:
    """A Minari dataset (already local: `minari.load_dataset(dataset_id)`) as Recordings.

    Each Minari episode has observations (L + 1, m) and actions (L, a): step t
    keeps observation t and action t (the final observation is dropped), so
    an episode gives L steps; episodes are padded to T = the longest (or
    `horizon`, which cuts longer ones). Needs the optional extra `minari`.
    """
    try:
        import minari
    except ImportError:
        raise ValueError("reading Minari datasets needs the optional extra: pip install -e \".[minari]\"") from None
    try:
        dataset = minari.load_dataset(dataset_id)
    except Exception as error:  # minari raises FileNotFoundError, ValueError, ... for unknown ids
        raise ValueError(f"Minari dataset {dataset_id!r} cannot be loaded ({type(error).__name__}: {error}); "
                         f"local datasets: {sorted(minari.list_local_datasets())}") from None
    episodes = list(dataset.iterate_episodes())
    if not episodes:
        raise RecordingsError(f"Minari dataset {dataset_id!r} has no episodes")
    obs0 = np.asarray(episodes[0].observations)
    if obs0.ndim != 2:
        raise RecordingsError(f"Minari dataset {dataset_id!r}: observations have shape {obs0.shape} per episode; "
                              "expected (L + 1, m) (a flat Box observation space)")
    lengths = [len(ep.actions) for ep in episodes]
    t = int(horizon or max(lengths))
    n, m, a = len(episodes), obs0.shape[1], np.asarray(episodes[0].actions).reshape(lengths[0], -1).shape[1]
    obs, actions = np.zeros((n, t, m), np.float32), np.zeros((n, t, a), np.float32)
    alive, rewards = np.zeros((n, t), np.float32), np.zeros((n, t), np.float32)
    for i, (ep, length) in enumerate(zip(episodes, lengths)):
        k = min(length, t)
        obs[i, :k] = np.asarray(ep.observations)[:k]
        obs[i, k:] = obs[i, k - 1]
        actions[i, :k] = np.asarray(ep.actions).reshape(length, a)[:k]
        rewards[i, :k] = np.asarray(ep.rewards)[:k]
        alive[i, :k] = 1.0
    space = dataset.action_space
    low, high = (np.asarray(space.low), np.asarray(space.high)) if hasattr(space, "low") else (None, None)
    env_id = (dataset.spec.env_spec.id if getattr(dataset.spec, "env_spec", None) is not None else None)
    return make_recordings(obs=obs, alive=alive, actions=actions, action_low=low, action_high=high, rewards=rewards,
                           metadata={"env": env_id, "source": f"minari:{dataset_id}"}, where=f"minari:{dataset_id}")


# -- the tube ------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class RecordedTubeConfig:
    """Settings of a tube from recordings (see the module docstring)."""

    gamma: float = 0.2
    """Allowed probability of a fresh trajectory outside the tube (joint) or a slice (per-step), in (0, 1)."""
    mu: float | None = None
    """Radius = mu * the counted order statistic (see `quantile`); >= 1. None: 1.0 under "claim" (the radius
    the claim needs, not more), 1.1 under "max" (`tube.config.default_mu`); `mu_used` is the value."""
    quantile: str = "claim"
    """"claim" (the k-th smallest counted score that the claim needs, `tube.order`) or "max" (the largest)."""
    delta: float = 1e-3
    """Target: confidence 1 - (1 - gamma)^N' >= 1 - delta, in (0, 1)."""
    statement: str = "joint"
    """"joint" (every slice at once) or "per-step"."""
    metric: str = "pca"
    """"pca" (the probe episodes' principal axes) or "ball" (identity)."""
    metric_floor: float = 2e-3
    """Smallest PCA axis relative to the largest (see `GoTubeConfig.metric_floor`)."""
    probe: int = 32
    """Episodes (the first ones of the file) that fix centre, metric and scale; the rest are counted."""
    with_action: bool = False
    """Tube in observation + action coordinates, actions scaled to [-1, 1] (the loop's units)."""
    space: str = "obs"
    """"obs" (the observations, with the actions if `with_action`) or "state" (the recordings' `state` array)."""
    dt: float | None = None
    """Seconds per step for the tube's t (None: the recordings' metadata "dt", else 1)."""

    @property
    def mu_used(self) -> float:
        """The μ used: `mu`, or its default for the quantile (`tube.config.default_mu`)."""
        from tubedagger.tube.config import default_mu

        return default_mu(self.quantile) if self.mu is None else float(self.mu)

    def __post_init__(self):
        checks = [("gamma", 0.0 < self.gamma < 1.0, "in (0, 1)"), ("mu", self.mu is None or self.mu >= 1.0, "None or >= 1"),
                  ("delta", 0.0 < self.delta < 1.0, "in (0, 1)"),
                  ("statement", self.statement in STATEMENTS, f"one of {STATEMENTS}"),
                  ("quantile", self.quantile in QUANTILES, f"one of {QUANTILES}"),
                  ("metric", self.metric in METRICS, f"one of {METRICS}"),
                  ("metric_floor", 0.0 < self.metric_floor <= 1.0, "in (0, 1]"),
                  ("probe", isinstance(self.probe, int) and self.probe >= 2, "an int >= 2"),
                  ("space", self.space in SPACES, f"one of {SPACES}"),
                  ("with_action", not (self.with_action and self.space == "state"),
                   "False with space 'state' (a state tube is over the state alone)"),
                  ("dt", self.dt is None or (math.isfinite(self.dt) and self.dt > 0), "None or > 0")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r}; allowed: {allowed}")

    @property
    def coordinates(self) -> str:
        """The tube's space as its metadata names it: "obs", "obs+action" or "state" (`tube.tube.ENV_COORDINATES`)."""
        return "obs+action" if self.with_action else self.space

    @property
    def order_samples(self) -> int:
        """The fewest counted episodes N' with (1 - gamma)^N' <= delta."""
        return math.ceil(math.log(self.delta) / math.log1p(-self.gamma))


def _held(rec: Recordings, with_action: bool, space: str = "obs") -> np.ndarray:
    """(N, T, d) the tube coordinates (observations, + actions, or states) with each finished episode's last
    live row held."""
    if space == "state":
        if rec.state is None:
            raise RecordingsError("a tube over the state needs a 'state' array (N, T, n); record one with "
                                  "`tubedagger host-collect ... --state-fn MODULE:CALLABLE`")
        ys = rec.state
    else:
        ys = rec.obs
    if with_action:
        if rec.actions is None or rec.action_low is None:
            raise RecordingsError("an obs+action tube needs 'actions', 'action_low' and 'action_high' arrays")
        unit = 2.0 * (rec.actions - rec.action_low) / (rec.action_high - rec.action_low) - 1.0
        ys = np.concatenate([ys, np.clip(unit, -1.0, 1.0)], axis=-1)
    last = (rec.alive.sum(axis=1) - 1).astype(int)  # index of each episode's last live step
    steps = np.minimum(np.arange(rec.horizon)[None, :], last[:, None])
    return np.take_along_axis(ys, steps[:, :, None], axis=1).astype(np.float64)


def recorded_tube(rec: Recordings, config: RecordedTubeConfig = RecordedTubeConfig()) -> tuple[Tube, dict]:
    """(tube, metadata) from recordings; the metadata states the claim (see the module docstring).

    Raises RecordingsError when there are not more episodes than `config.probe`.
    """
    from tubedagger import __version__

    if rec.episodes <= config.probe:
        raise RecordingsError(f"{rec.episodes} episodes recorded; the tube needs more than probe = {config.probe} "
                              f"(and {config.order_samples} counted ones for confidence 1 - delta = "
                              f"{1 - config.delta:g} at gamma = {config.gamma:g})")
    ys = _held(rec, config.with_action, config.space)
    probe, counted = ys[:config.probe], ys[config.probe:]
    horizon, dim = ys.shape[1:]
    center = probe.mean(axis=0)
    if config.metric == "pca":
        metric = pca_metric(np.swapaxes(probe - center[None], 0, 1), config.metric_floor)
    else:
        metric = np.broadcast_to(np.eye(dim), (horizon, dim, dim))
    center, metric = center.astype(np.float32), metric.astype(np.float32)
    metric = 0.5 * (metric + np.swapaxes(metric, 1, 2))  # exactly symmetric after rounding, as compute_tube's
    scale = calibrated_scale(host_distances(center, metric, probe), config.gamma)
    dist = host_distances(center, metric, counted)  # (N', T)
    samples = counted.shape[0]
    radius, _, rank, miss, joint = order_radius(dist, scale, rule=config.quantile, gamma=config.gamma,
                                                delta=config.delta, mu=config.mu_used,
                                                joint=config.statement == "joint")
    confidence = 1.0 - miss
    converged = miss <= config.delta
    if not converged:
        warnings.warn(f"{samples} counted episodes give confidence {confidence:.4f} < 1 - delta = "
                      f"{1 - config.delta:.4f}; {config.order_samples} are needed at gamma = {config.gamma:g}",
                      CoverageWarning, stacklevel=2)
    dt = config.dt or float(rec.metadata.get("dt") or 1.0)
    tube = Tube(t=jnp.asarray(np.arange(horizon) * dt, jnp.float32), center=jnp.asarray(center),
                coordinates=ENV_COORDINATES[config.coordinates],
                metric=jnp.asarray(metric), radius=jnp.asarray(radius))
    inside = "inside every slice" if config.statement == "joint" else "inside slice t (each step on its own)"
    radius_words = order.rank_words(rank, samples, config.gamma, config.delta, config.quantile)
    claim = (f"P(a fresh trajectory from {start_words('recorded')} lies {inside}) >= {1 - config.gamma:.4g} "
             f"at confidence {order.confidence_words(miss)} (a tube over {SPACE_WORDS[config.coordinates]}; "
             f"radius: {radius_words}, from {samples} recorded episodes; {config.probe} more fixed the centre, "
             "metric and scale)")
    meta = {
        "system": "recorded", "env": rec.metadata.get("env"), "source": rec.metadata.get("source"),
        "coordinates": config.coordinates, "with_action": config.with_action,
        "state_dim": dim, "dt": dt, "statement": config.statement, "initial_set": "recorded",
        "bound": "order", "bound_status": "distribution-free (order statistics over recorded episodes)",
        "gamma": config.gamma, "probability": 1.0 - config.gamma, "mu": config.mu_used, "r0": None,
        "delta": config.delta, "order_confidence": confidence, "order_miss": miss, "order_rank": rank,
        "quantile": config.quantile, "joint_quantile": joint, "claim": claim, "samples": samples, "probe_samples": config.probe,
        "recorded_episodes": rec.episodes, "metric_type": config.metric, "center_type": "mean",
        "min_coverage": confidence, "target": 1.0 - config.delta, "converged": converged,
        "expert_calls": int(np.sum(np.asarray(rec.alive) > 0)), "package_version": __version__,
    }
    if config.space == "state":  # the function that read the states: host-run's --state-fn should be the same
        meta["state_fn"] = rec.metadata.get("state_fn")
    return tube, meta

