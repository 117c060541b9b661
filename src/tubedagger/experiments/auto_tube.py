"""`[tube] construction = "auto"`: one rule, the same for every env, picks the tube and the gate's thresholds.

    choice = choose_tube(resolved, horizon=1000, sigma=0.1, base=TubeSettings())
    choice.tube, choice.metadata     # the chosen tube, recalibrated: ratio 1 is its boundary
    print(choice.table())            # every candidate's diagnostics, the chosen one marked

**The candidates** (`candidates`): a tube over the observations, over the
observations + the novice's proposal, and over the physical state where it
is not the observation; each with the radius the claim P >= 0.8 needs
(γ 0.2), the claim P >= 0.95 (γ 0.05), or the largest counted score
("max"), each at μ 1.0 and 1.1. Every other GoTube setting is the sweep's
`[tube]` table's.

**What it costs the expert, counted** (`AutoChoice.expert_calls`): one probe,
one calibration and one counted batch of noisy-expert rollouts (σ the
loop's), each recording every coordinate at once (`tube.systems.EVERY_SPACE`),
so every candidate comes from the same rollouts and the same keys as
GoTube's tube of that candidate; `noisy_episodes` fresh noisy-expert episodes
(keys apart from the tube's) that score every candidate; `demos` expert
demonstrations for the BC novice. The novices' own episodes ask no expert.

**The rule** (written down before it was run on the paper's envs; docs/tubes.md):

1. *Recalibrate.* A candidate's peak ratio in a fresh noisy-expert episode is
   max_t |A_t (y_t - c_t)| / r_t over its live steps (its y_t holding the
   executed noisy action where the tube is over obs+action: the proposal of a
   novice that acts as well as the noisy expert). Its radius is multiplied
   by q, the k-th smallest of the `noisy_episodes` peaks, k the order
   statistic that the claim P >= 1 - AUTO_GAMMA needs at confidence 1 - δ
   (`tube.order.claim_rank`). Ratio 1 of the recalibrated tube is a boundary
   that a fresh noisy-expert episode crosses with probability <= AUTO_GAMMA,
   at that confidence: one meaning of the thresholds for every env and every
   candidate. Candidates that differ only in their radius' scale (the
   quantile rule at one γ, μ) become the same tube.
2. *Thresholds.* (β−, β+) = AUTO_PAIR on the recalibrated tube: take over when
   the state leaves it, hand back once it is halfway inside. In the
   candidate's own units: (0.5 q, q).
3. *Missed failures first.* Keep the candidates whose missed-failure rate at
   β+ (the bad episodes of an untrained and of the BC novice, each rolled out
   alone, in which the ratio never crossed β+) is within MISSED_TOLERANCE of
   the lowest.
4. *Then the earliest alarm.* Among those, the smallest mean alarm time over
   the BC novice's bad episodes (the first novice the loop's gate watches; the
   untrained one never collects): the fraction of an episode's live steps
   before the ratio first crossed β+ (1 for a missed one). At one false-alarm
   rate (step 1), the tube that tells a failing novice from the expert
   soonest.
5. *Ties:* the order of `candidates` (observations first; the claim radius at
   γ 0.2 and μ 1.0 first).

Volume is not in the rule: tubes over spaces of other dimensions have no
common unit of volume. The false-alarm rate enters through step 1, which
puts every candidate at the same one.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from tubedagger.experiments.tube_sources import BuiltTube, TubeSource
from tubedagger.loop.config import DEFAULT_SIGMA

AUTO = "auto"
"""The `[tube] construction` (and the tube variant) whose tube this module chooses."""
AUTO_PAIR = (0.5, 1.0)
"""(β−, β+) on the recalibrated tube (rule step 2)."""
AUTO_GAMMA = 0.2
"""The recalibrated boundary is crossed by a fresh noisy-expert episode with probability <= this (step 1)."""
MISSED_TOLERANCE = 0.05
"""Candidates within this of the lowest missed-failure rate count as tied (step 3)."""
RAW_BETA_PLUS = 0.8
"""β+ of the table's raw columns: each candidate at its own radius, with the demo's β+."""
RADIUS_RULES = (("claim", 0.2), ("claim", 0.05), ("max", 0.2))
"""(quantile rule, γ) of the candidates; "max" takes the largest score, γ then sets only the joint scale."""
MUS = (1.0, 1.1)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Candidate:
    """One tube construction the rule may choose."""

    space: str
    """"obs", "obs+action" or "state"."""
    quantile: str
    gamma: float
    mu: float

    @property
    def label(self) -> str:
        return f"{self.space}, {self.quantile} γ {self.gamma:g}, μ {self.mu:g}"

    def settings(self, base):
        """`base` (a GoTubeConfig or the sweep's TubeSettings) with this candidate's radius fields."""
        return dataclasses.replace(base, gamma=self.gamma, quantile=self.quantile, mu=self.mu)


def candidates(spaces: tuple[str, ...]) -> list[Candidate]:
    """Every candidate over `spaces`, in the rule's order of preference (step 5)."""
    return [Candidate(space=space, quantile=quantile, gamma=gamma, mu=mu)
            for space in spaces for quantile, gamma in RADIUS_RULES for mu in MUS]


@dataclasses.dataclass(frozen=True, kw_only=True)
class AutoSettings:
    """How many episodes the rule's diagnostics use, and the BC novice's training (the loop's)."""

    noisy_episodes: int = 256
    """Fresh noisy-expert episodes that recalibrate and score every candidate."""
    novice_episodes: int = 64
    """Episodes of each novice (untrained, BC)."""
    demos: int = 2
    """Deterministic expert demonstrations of the BC novice (the loop's expert_episodes)."""
    train_steps: int = 300
    """Adam steps of the BC novice (the loop's train_steps)."""
    bad_fraction: float = 0.5
    """A novice episode is bad when it fails early or returns less than this fraction of the solved reward."""
    obs_normalizer: str | None = None
    """The novices' input scaling (`LoopConfig.obs_normalizer`); None: the loop's default."""

    def __post_init__(self):
        checks = [
            ("noisy_episodes", isinstance(self.noisy_episodes, int) and self.noisy_episodes >= 16, "an integer >= 16"),
            ("novice_episodes", isinstance(self.novice_episodes, int) and self.novice_episodes >= 1,
             "an integer >= 1"),
        ]
        from tubedagger.experiments.gate_quality import check_settings, novice_checks

        check_settings(self, checks + novice_checks(self))


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scored:
    """A candidate's diagnostics (see the module docstring)."""

    candidate: Candidate
    raw_false_alarm: float
    """Fraction of the fresh noisy-expert episodes whose ratio at the candidate's own radius crossed RAW_BETA_PLUS."""
    raw_missed: float
    """Missed-failure rate at the candidate's own radius and RAW_BETA_PLUS (NaN: no novice episode went bad)."""
    scale: float
    """q: the recalibration factor of the radius (step 1)."""
    false_alarm: float
    """Fraction of the same noisy-expert episodes that cross β+ of the recalibrated tube (<= AUTO_GAMMA)."""
    missed: float
    """Missed-failure rate at β+ of the recalibrated tube."""
    alarm_time: float
    """Mean fraction of a bad BC-novice episode's live steps before its first alarm (1: missed)."""
    mean_log_radius: float
    """Mean over slices of log r_t of the candidate's own tube (its size in its own space)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class AutoChoice:
    """What the rule chose, from what, and what it cost."""

    chosen: int
    """Index into `scored`."""
    scored: tuple[Scored, ...]
    reason: str
    """One sentence: why this candidate."""
    tube: object
    """The chosen candidate's tube, its radius multiplied by its `scale`."""
    metadata: dict
    extras: dict
    expert_calls: dict
    """{"tube rollouts": ..., "noisy episodes": ..., "demonstrations": ..., "total": ...}."""
    bad_novice_episodes: int
    recalibration_rank: int
    recalibration_miss: float

    @property
    def candidate(self) -> Candidate:
        return self.scored[self.chosen].candidate

    @property
    def thresholds(self) -> tuple[float, float]:
        """(β−, β+) of the gate on the chosen tube."""
        return AUTO_PAIR

    def rows(self) -> list[dict]:
        """One JSON-ready row per candidate, the chosen one marked."""
        return [{"candidate": s.candidate.label, "space": s.candidate.space, "quantile": s.candidate.quantile,
                 "gamma": s.candidate.gamma, "mu": s.candidate.mu, "raw_false_alarm": s.raw_false_alarm,
                 "raw_missed": s.raw_missed, "scale": s.scale, "false_alarm": s.false_alarm, "missed": s.missed,
                 "alarm_time": s.alarm_time, "mean_log_radius": s.mean_log_radius, "chosen": i == self.chosen}
                for i, s in enumerate(self.scored)]


def table(rows: list[dict]) -> str:
    """The candidates' diagnostics as a Markdown table (rows as `AutoChoice.rows` gives them)."""
    def rate(value):
        return "–" if value is None or not math.isfinite(value) else f"{value:.1%}"

    lines = [f"| candidate | false alarms at its own radius, β+ {RAW_BETA_PLUS:g} | missed failures there | "
             "recalibration q | false alarms at β+ 1 | missed failures at β+ 1 | mean alarm time | chosen |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['candidate']} | {rate(row['raw_false_alarm'])} | {rate(row['raw_missed'])} | "
                     f"{row['scale']:.3g} | {rate(row['false_alarm'])} | {rate(row['missed'])} | "
                     f"{row['alarm_time']:.2f} | {'**chosen**' if row['chosen'] else ''} |")
    return "\n".join(lines)


def choice_words(meta: dict) -> str:
    """What construction "auto" chose and why, then every candidate's diagnostics: from a tube file's metadata."""
    low, high = meta["auto_thresholds"]
    scale = meta["auto_scale"]
    return "\n".join([f"construction auto chose {meta['candidate']}: {meta['auto_reason']}. Its gate: (β−, β+) = "
                       f"({low:g}, {high:g}) on the recalibrated tube, ({low * scale:.3g}, {high * scale:.3g}) in "
                       "the candidate's own radius.", "", table(meta["auto_table"]), ""])


def apply_rule(scored: list[Scored]) -> tuple[int, str]:
    """(index of the chosen candidate, why): steps 3 to 5 of the rule over candidates in preference order."""
    missed = np.array([s.missed for s in scored], np.float64)
    if np.all(np.isnan(missed)):  # no novice episode went bad: nothing to miss, the earliest alarm decides
        eligible = list(range(len(scored)))
        why = "no novice episode went bad, so no candidate missed a failure"
    else:
        lowest = float(np.nanmin(missed))
        eligible = [i for i, m in enumerate(missed) if math.isfinite(m) and m <= lowest + MISSED_TOLERANCE]
        why = (f"{len(eligible)} of {len(scored)} candidates miss at most {lowest + MISSED_TOLERANCE:.1%} of the "
               f"failing novice episodes (the lowest {lowest:.1%} + {MISSED_TOLERANCE:.0%})")
    times = np.array([scored[i].alarm_time for i in eligible])
    earliest = float(times.min())
    chosen = eligible[int(np.flatnonzero(times <= earliest)[0])]  # the first in preference order among ties
    return chosen, f"{why}; among them it raises its alarm earliest (mean alarm time {earliest:.2f} of an episode)"


def choose_tube(resolved, *, horizon: int, sigma: float = DEFAULT_SIGMA, base=None, seed: int = 0,
                settings: AutoSettings | None = None, progress_fn=None) -> AutoChoice:
    """Build every candidate from one set of noisy-expert rollouts, score them, and apply the rule.

    `resolved` the expert (`experiments.expert_tube.ResolvedExpert`), `horizon` the tube's slices, `sigma` the
    noise on the expert's executed actions (the loop's), `base` the GoTube settings every candidate shares
    (None: `GoTubeConfig()`; the initial set must be the env's resets), `seed` the tube's seed (its rollouts use
    GoTube's keys for it). `progress_fn(what)` is called with a short string before each stage.
    """
    import jax

    from tubedagger.experiments.expert_tube import closed_loop_env
    from tubedagger.experiments.gate_quality import GateQualitySettings, loop_novices
    from tubedagger.tube.config import GoTubeConfig
    from tubedagger.tube.order import claim_rank, kth_smallest
    from tubedagger.tube.systems import EVERY_SPACE, env_closed_loop

    settings = settings or AutoSettings()
    base = base or GoTubeConfig()
    if (base.initial_set or "reset") != "reset" or base.statement != "joint" or base.bound != "order":
        raise ValueError(f"construction 'auto' builds joint order-statistic tubes from the env's resets; the [tube] "
                         f"table has initial_set {base.initial_set!r}, statement {base.statement!r}, bound "
                         f"{base.bound!r} (allowed: reset, joint, order)")
    if base.metric not in ("pca", "ball"):
        raise ValueError(f"construction 'auto': metric {base.metric!r}; allowed: pca, ball")
    say = progress_fn or (lambda what: None)
    env, expert = closed_loop_env(resolved), resolved.expert
    policy = expert.policy(deterministic=True)
    system = env_closed_loop(env, policy, horizon=horizon, space=EVERY_SPACE, env_name=resolved.env_name,
                             action_noise=float(sigma))
    batch = base.batch_size
    say("tube rollouts")
    probe, calibration, counted = _family_rollouts(system, batch, seed)
    columns = _columns(expert.obs_size, expert.action_size, probe.shape[-1])
    spaces = ("obs", "obs+action") + (() if _state_is_obs(probe, columns) else ("state",))
    say("noisy-expert episodes")
    noisy, noisy_alive = _noisy_episodes(env, policy, expert, horizon, sigma, seed, settings.noisy_episodes)
    say("novice episodes")
    quality = GateQualitySettings(demos=settings.demos, train_steps=settings.train_steps,
                                  bad_fraction=settings.bad_fraction, obs_normalizer=settings.obs_normalizer,
                                  seed=seed, sigma=float(sigma))
    novice, states, episode_key = loop_novices(resolved, quality, horizon)
    novice_ys, novice_alive, bad = _novice_episodes(resolved, env, novice, states, episode_key, horizon,
                                                    settings)
    k, miss = claim_rank(settings.noisy_episodes, AUTO_GAMMA, base.delta)
    times = (np.arange(horizon) * system.dt).astype(np.float32)

    say("scoring the candidates")
    scored, tubes, shared = [], [], {}
    for candidate in candidates(spaces):
        cols = columns[candidate.space]
        if candidate.space not in shared:  # what the candidates of one space share, computed once
            shape = _space_shape(base, probe, calibration, counted, cols)
            first = _candidate_tube(candidate, base, probe, calibration, counted, cols, times, shape)
            shared[candidate.space] = (shape, _episode_distances(first, noisy[..., cols]),
                                       _episode_distances(first, novice_ys[..., cols]))
        shape, noisy_distances, novice_distances = shared[candidate.space]
        tube = _candidate_tube(candidate, base, probe, calibration, counted, cols, times, shape)
        peaks = np.nanmax(_ratios(tube, noisy[..., cols], noisy_alive, noisy_distances), axis=-1)  # (E,)
        novice_ratio = _ratios(tube, novice_ys[..., cols], novice_alive, novice_distances)  # (2, E', T)
        q = float(kth_smallest(peaks, k))
        tubes.append((tube, q))
        scored.append(Scored(candidate=candidate, raw_false_alarm=float(np.mean(peaks > RAW_BETA_PLUS)),
                             raw_missed=_missed(novice_ratio > RAW_BETA_PLUS, bad),
                             scale=q, false_alarm=float(np.mean(peaks / q > AUTO_PAIR[1])),
                             missed=_missed(novice_ratio / q > AUTO_PAIR[1], bad),
                             alarm_time=_alarm_time(novice_ratio / q > AUTO_PAIR[1], novice_alive, bad),
                             mean_log_radius=float(np.mean(np.log(np.asarray(tube.radius, np.float64))))))
    chosen, reason = apply_rule(scored)
    tube, q = tubes[chosen]
    tube = dataclasses.replace(tube, radius=jax.numpy.asarray(np.asarray(tube.radius) * np.float32(q)))
    calls = {"tube rollouts": 3 * batch * horizon, "noisy episodes": settings.noisy_episodes * horizon,
             "demonstrations": settings.demos * horizon}
    calls["total"] = sum(calls.values())
    choice = AutoChoice(chosen=chosen, scored=tuple(scored), reason=reason, tube=tube, metadata={}, extras={},
                        expert_calls=calls, bad_novice_episodes=int(bad.sum()), recalibration_rank=int(k),
                        recalibration_miss=float(miss))
    metadata = _metadata(choice, resolved, system, base, sigma, seed, settings, horizon)
    return dataclasses.replace(choice, metadata=metadata,
                               extras={"candidate_radius": np.asarray(tubes[chosen][0].radius)})


def _family_rollouts(system, batch: int, seed: int):
    """(probe, calibration, counted) outputs (B, T, M) of GoTube's three batches for `seed`: the same starts,
    noise and keys as `tube.gotube.compute_tube` draws for a reset-start joint tube (row 0 of the probe from the
    nominal state)."""
    import jax
    import jax.numpy as jnp

    from tubedagger.tube.gotube import CALIBRATION_STREAM

    key = jax.random.PRNGKey(seed)
    rollout = jax.jit(lambda keys, nominal: system.map_starts(system.reset_trajectory, (keys, nominal)))

    def run(batch_key, probe: bool):
        nominal = (jnp.arange(batch) == 0) & probe
        ys = np.asarray(rollout(jax.random.split(batch_key, batch), nominal))
        if not np.all(np.isfinite(ys)):
            raise ValueError(f"system {system.name!r}: the noisy expert's rollouts are not finite; a tube needs "
                             "finite trajectories")
        return ys

    return (run(jax.random.fold_in(key, 0), True),
            run(jax.random.fold_in(jax.random.fold_in(key, CALIBRATION_STREAM), 0), False),
            run(jax.random.fold_in(key, 1), False))


def _columns(obs_size: int, action_size: int, width: int) -> dict[str, np.ndarray]:
    """Each space's columns of an EVERY_SPACE row (obs, action, state)."""
    return {"obs": np.arange(obs_size), "obs+action": np.arange(obs_size + action_size),
            "state": np.arange(obs_size + action_size, width)}


def _state_is_obs(probe: np.ndarray, columns: dict) -> bool:
    """Whether the physical state is the observation (inverted_pendulum: (q, qd)): then no state candidate."""
    obs, state = probe[..., columns["obs"]], probe[..., columns["state"]]
    return obs.shape == state.shape and bool(np.allclose(obs, state, atol=1e-6))


def _space_shape(base, probe, calibration, counted, columns) -> tuple[np.ndarray, ...]:
    """(centre (T, m), metric (T, m, m), calibration distances (B, T), counted distances (B, T)) of one space:
    what every candidate over it shares (the centre and metric come from the probe alone, whatever γ or μ)."""
    from tubedagger.tube.gotube import host_distances, probe_shape

    center, metric = probe_shape(None, base, probe[..., columns], None)
    return (center, metric, host_distances(center, metric, calibration[..., columns]),
            host_distances(center, metric, counted[..., columns]))


def _candidate_tube(candidate: Candidate, base, probe, calibration, counted, columns, times, shape=None):
    """The candidate's GoTube tube from the family's batches: centre and metric from the probe, the joint scale
    from the calibration batch, the radius the order statistic of the counted batch (`tube.gotube`). `shape`:
    its space's `_space_shape`, when the caller has it already."""
    import jax.numpy as jnp

    from tubedagger.tube.gotube import calibrated_scale, order_radius
    from tubedagger.tube.tube import ENV_COORDINATES, Tube

    config = candidate.settings(base)
    center, metric, calibrated, distances = shape or _space_shape(config, probe, calibration, counted, columns)
    radius = order_radius(distances, calibrated_scale(calibrated, config.gamma), rule=config.quantile_rule,
                          gamma=config.gamma, delta=config.delta, mu=config.mu_used, joint=True)[0]
    return Tube(t=jnp.asarray(times), center=jnp.asarray(center), metric=jnp.asarray(metric),
                radius=jnp.asarray(radius), coordinates=ENV_COORDINATES[candidate.space])


def _episode_distances(tube, ys: np.ndarray) -> np.ndarray:
    """|A_t (y_t - c_t)| (..., T) of outputs ys (..., T, m), on the host."""
    from tubedagger.tube.gotube import host_distances

    flat = ys.reshape((-1,) + ys.shape[-2:])
    return host_distances(np.asarray(tube.center), np.asarray(tube.metric), flat).reshape(ys.shape[:-1])


def _ratios(tube, ys: np.ndarray, alive: np.ndarray, distances: np.ndarray | None = None) -> np.ndarray:
    """The tube ratio (..., T) of outputs ys (..., T, m), NaN where not alive: `tube.tube.ratio` on the host.
    `distances`: `_episode_distances(tube, ys)` where the caller has them (tubes of one space share them)."""
    values = (_episode_distances(tube, ys) if distances is None else distances) / np.asarray(tube.radius, np.float64)
    return np.where(alive > 0, values, np.nan)


def _peaks(tube, ys, alive) -> np.ndarray:
    """(E,) each episode's largest ratio over its live steps."""
    return np.nanmax(_ratios(tube, ys, alive), axis=-1)


def _missed(alarm: np.ndarray, bad: np.ndarray) -> float:
    """Of the bad episodes (bad (2, E)), the fraction without an alarm at any live step (alarm (2, E, T))."""
    hit = np.any(alarm, axis=-1)  # NaN compares False: the dead steps raise none
    return float(np.sum(bad & ~hit) / bad.sum()) if bad.any() else float("nan")


def _alarm_time(alarm: np.ndarray, alive: np.ndarray, bad: np.ndarray) -> float:
    """Mean over the BC novice's bad episodes (row 1 of (2, E, ...)) of (steps before the first alarm) /
    (live steps), 1 where none came: the BC novice is the first one the loop's gate watches (the untrained
    one never collects). No bad BC episode: over the untrained novice's; none at all: 1."""
    row = 1 if bad[1].any() else 0
    if not bad[row].any():
        return 1.0
    alarm, alive, bad = alarm[row], alive[row], bad[row]
    live = np.maximum((alive > 0).sum(axis=-1), 1)
    first = np.where(alarm.any(axis=-1), np.argmax(alarm, axis=-1), live)
    return float(np.mean((first / live)[bad]))


def _noisy_episodes(env, policy, expert, horizon: int, sigma: float, seed: int, episodes: int):
    """(outputs (E, T, M), alive (E, T)) of fresh noisy-expert episodes, every coordinate recorded, keys apart
    from the tube's.

    y_t holds the observation, the executed action clip(a*_t + σ z_t) and the state. The noisy expert stands
    for a novice that acts as well as it does: where the gate compares the novice's proposal (obs+action), the
    proposal such a novice makes is the noisy action, not a*_t (with a*_t, the only spread of the action is
    what the state's spread makes of it, and every novice would be outside, the gate always taking over).
    """
    import jax
    import jax.numpy as jnp

    from tubedagger.envs.rollout import noisy_expert_action, unroll
    from tubedagger.envs.state import physical_state
    from tubedagger.tube.systems import start_keys

    key = jax.random.fold_in(jax.random.PRNGKey(seed), 0x6175746F)  # "auto": no tube's or diagnosis's keys

    @jax.jit
    def run(keys):
        def one(k):
            reset_key, noise_key = start_keys(k)
            noise = sigma * jax.random.normal(noise_key, (horizon, expert.action_size))

            def act(carry, state, alive, w):
                executed = noisy_expert_action(policy(state.obs, k), w, low=-1.0, high=1.0)
                return carry, executed, jnp.concatenate([state.obs, executed, physical_state(env, state)])

            steps = unroll(env, env.reset(reset_key), act, noise)[1]
            return steps.extra, steps.alive

        return jax.vmap(one)(keys)

    ys, alive = run(jax.random.split(key, episodes))
    return np.asarray(ys), np.asarray(alive)


def _novice_episodes(resolved, env, novice, states, key, horizon: int, settings: AutoSettings):
    """(outputs (2, E', T, M), alive (2, E', T), bad (2, E')) of the untrained and the BC novice rolled out
    alone (their clipped actions in the y_t: the proposal the gate compares)."""
    import jax
    import jax.numpy as jnp

    from tubedagger.envs.registry import env_spec
    from tubedagger.envs.rollout import unroll
    from tubedagger.envs.state import physical_state

    spec = env_spec(resolved.env_name)
    solved = spec.solved_reward * horizon / spec.episode_length  # a shorter tube: the same reward rate

    @jax.jit
    def run(state, keys):
        def one(k):
            def act(carry, env_state, alive, t):
                action = jnp.clip(novice.action(state, env_state.obs), -1.0, 1.0)
                return carry, action, jnp.concatenate([env_state.obs, action, physical_state(env, env_state)])

            steps = unroll(env, env.reset(k), act, jnp.arange(horizon), failures=True)[1]
            bad = (steps.failed.sum() > 0) | (steps.reward.sum() < settings.bad_fraction * solved)
            return steps.extra, steps.alive, bad

        return jax.vmap(one)(keys)

    keys = jax.random.split(key, settings.novice_episodes)
    out = [run(state, keys) for state in states]
    return tuple(np.stack([np.asarray(o[i]) for o in out]) for i in range(3))


def _metadata(choice: AutoChoice, resolved, system, base, sigma, seed, settings, horizon) -> dict:
    """The chosen tube's JSON metadata (`tube.io`), with the rule's table and its claim in words."""
    from tubedagger import __version__
    from tubedagger.tube.order import confidence_words

    candidate = choice.candidate
    config = candidate.settings(base)
    claim = (f"P(a fresh noisy-expert episode (σ {sigma:g}) from the env's resets lies inside every slice) >= "
             f"{1 - AUTO_GAMMA:.4g} at confidence {confidence_words(choice.recalibration_miss)}: the radius of "
             f"the {candidate.label} tube times the {choice.recalibration_rank}th smallest of "
             f"{settings.noisy_episodes} fresh episodes' peak ratios")
    return {
        "system": resolved.env_name, "env": resolved.env_name, "coordinates": choice.tube.coordinates,
        "construction": AUTO, "candidate": candidate.label, "auto_reason": choice.reason,
        "auto_table": choice.rows(), "auto_thresholds": list(AUTO_PAIR), "auto_gamma": AUTO_GAMMA,
        "auto_settings": dataclasses.asdict(settings), "auto_scale": choice.scored[choice.chosen].scale,
        "expert_hash": resolved.sha256, "expert_path": str(resolved.path),
        "obs_mask": resolved.expert.metadata.get("obs_mask"), "state_dim": int(system.state_dim),
        "center0": [float(v) for v in system.center0], "dt": float(system.dt), "statement": "joint",
        "initial_set": "reset", "bound": "order", "bound_status": "distribution-free (order statistics)",
        "gamma": AUTO_GAMMA, "probability": 1.0 - AUTO_GAMMA, "mu": config.mu_used, "r0": None,
        "delta": base.delta, "order_confidence": 1.0 - choice.recalibration_miss,
        "order_miss": choice.recalibration_miss, "order_rank": choice.recalibration_rank,
        "quantile": "claim", "samples": settings.noisy_episodes, "min_coverage": 1.0 - choice.recalibration_miss,
        "target": 1.0 - base.delta, "converged": bool(choice.recalibration_miss <= base.delta),
        "action_noise": float(sigma), "claim": claim, "rollouts": 3 * base.batch_size,
        "expert_calls": choice.expert_calls["total"], "expert_calls_parts": choice.expert_calls,
        "batch_size": base.batch_size, "metric_type": base.metric, "center_type": base.center,
        "horizon": int(horizon), "seed": int(seed), "package_version": __version__,
    }


RULE = {"pair": list(AUTO_PAIR), "gamma": AUTO_GAMMA, "missed_tolerance": MISSED_TOLERANCE,
        "radius_rules": [list(rule) for rule in RADIUS_RULES], "mus": list(MUS), "alarm_time": "bc novice",
        "version": 1}
"""The rule's constants, in the record of every auto tube: a changed rule never reuses a stored tube."""


def auto_source(settings, sigma: float, loop=None):
    """The `TubeSource` of construction "auto" for the sweep's `[tube]` table `settings`, in a loop of noise
    `sigma` whose BC novice `loop` (a LoopConfig; None: the defaults) trains."""
    from tubedagger.loop.config import LoopConfig

    loop = loop or LoopConfig()
    return AutoSource(settings=settings, sigma=float(sigma), auto=AutoSettings(
        demos=max(int(loop.expert_episodes), 1), train_steps=int(loop.train_steps),
        obs_normalizer=loop.obs_normalizer))


@dataclasses.dataclass(frozen=True, kw_only=True)
class AutoSource(TubeSource):
    """The tube the rule chooses (`choose_tube`), as a sweep's tube source (variant "auto")."""

    settings: object
    """The sweep's `[tube]` table: the GoTube settings every candidate shares."""
    sigma: float
    auto: AutoSettings = AutoSettings()
    name: str = AUTO

    def record(self, request) -> dict:
        from tubedagger.experiments.expert_tube import settings_record

        record = settings_record(request.resolved, self.settings, space="obs", horizon=request.horizon,
                                 seed=request.seed, action_noise=self.sigma)
        return {**record, "variant": AUTO, "rule": RULE, "auto": dataclasses.asdict(self.auto)}

    def build(self, request) -> BuiltTube:
        from tubedagger.experiments.expert_tube import gotube_config

        choice = choose_tube(request.resolved, horizon=request.horizon, sigma=self.sigma,
                             base=gotube_config(self.settings), seed=request.seed, settings=self.auto)
        return BuiltTube(tube=choice.tube, metadata=choice.metadata, extras=choice.extras)

    def identity(self) -> dict:
        return {}  # the cells' ids hold the [tube] table, construction included
