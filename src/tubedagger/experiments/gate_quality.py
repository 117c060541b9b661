"""A tube gate's operating point: how often it raises a false alarm, and how often it misses a failure.

    quality = gate_quality(tube, metadata, resolved, GateQualitySettings(beta_plus=0.8))
    quality.summary()  # {"gate/false_alarm": ..., "gate/missed_failure": ..., ...}

* **False alarms**: the noisy expert's own episodes (its executed action
  clip(a* + σ z), as the loop's supervisor mode executes it) in which the
  ratio crosses β+ at least once. The expert needs no help there; every
  such take-over is an expert call the gate asks for without cause.
* **Missed failures**: novice episodes that go wrong (an early failure, or a
  return below `bad_fraction` × the env's solved reward) during which the
  ratio never crossed β+ before the episode ended (over a tube shorter than
  the episode, the solved reward is scaled to the tube's horizon). The gate would have
  left a failing novice alone. Two novices, both rolled out alone
  (ungated): an untrained one (fresh initialisation) and the BC novice of
  `demos` deterministic expert demonstrations, trained for `train_steps`
  MSE steps, as the loop's first iteration trains it.

The rate is over the bad episodes of both novices together (NaN when none
went wrong). Together the two rates say whether a tube can work as a gate
before a sweep is run: a tube the noisy expert leaves gives false alarms
(the expert never hands back), a tube that holds failing novices misses
them (the novice acts where it should not).

Every rollout here is counted in `expert_calls` (demonstrations and the
noisy expert's episodes: one call per step); the novices' episodes ask no
expert.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from tubedagger.loop.config import DEFAULT_SIGMA


@dataclasses.dataclass(frozen=True, kw_only=True)
class GateQualitySettings:
    """How `gate_quality` probes a tube (sigma and betas default to the loop's and the demo's)."""

    episodes: int = 64
    """Episodes of the noisy expert, and of each novice."""
    sigma: float = DEFAULT_SIGMA
    """σ of the noise on the noisy expert's executed actions (the loop's)."""
    beta_plus: float = 0.8
    """Take-over threshold on the tube ratio."""
    demos: int = 2
    """Deterministic expert demonstrations the BC novice is trained on (the loop's expert_episodes)."""
    train_steps: int = 300
    """Adam steps of the BC novice (the loop's train_steps)."""
    bad_fraction: float = 0.5
    """A novice episode is bad when it fails early or returns less than this fraction of the solved reward."""
    obs_normalizer: str | None = None
    """The novices' input scaling (`LoopConfig.obs_normalizer`); None: the loop's default, so that the BC novice
    is the loop's first novice."""
    seed: int = 0

    def __post_init__(self):
        checks = [
            ("episodes", isinstance(self.episodes, int) and self.episodes >= 1, "an integer >= 1"),
            ("sigma", math.isfinite(self.sigma) and self.sigma >= 0, "a finite number >= 0"),
            ("beta_plus", math.isfinite(self.beta_plus) and self.beta_plus > 0, "a finite number > 0"),
        ]
        check_settings(self, checks + novice_checks(self))


def novice_checks(settings) -> list[tuple[str, bool, str]]:
    """The checks of the fields that make the probing novices (`demos`, `train_steps`, `bad_fraction`,
    `obs_normalizer`), shared by `GateQualitySettings` and `auto_tube.AutoSettings`."""
    return [
        ("demos", isinstance(settings.demos, int) and settings.demos >= 1, "an integer >= 1"),
        ("train_steps", isinstance(settings.train_steps, int) and settings.train_steps >= 1, "an integer >= 1"),
        ("bad_fraction", math.isfinite(settings.bad_fraction) and 0 < settings.bad_fraction <= 1, "in (0, 1]"),
        ("obs_normalizer", settings.obs_normalizer in (None, "none", "demos", "expert"),
         "None (the loop's default), 'none', 'demos' or 'expert'"),
    ]


def check_settings(settings, checks: list[tuple[str, bool, str]]) -> None:
    """ValueError naming the first field of `settings` whose check (name, ok, allowed) failed."""
    for name, ok, allowed in checks:
        if not ok:
            raise ValueError(f"{name} = {getattr(settings, name)!r}; it must be {allowed}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class GateQuality:
    """The measured operating point (see the module docstring)."""

    settings: GateQualitySettings
    noisy_alarm: np.ndarray
    """(episodes,) bool: the noisy expert's episode crossed beta_plus."""
    novice_bad: np.ndarray
    """(2, episodes) bool: untrained / BC novice episode went wrong."""
    novice_alarm: np.ndarray
    """(2, episodes) bool: the ratio crossed beta_plus during the live part of the novice episode."""
    expert_calls: int

    def summary(self) -> dict[str, float]:
        bad = self.novice_bad
        missed = bad & ~self.novice_alarm
        return {"gate/false_alarm": float(self.noisy_alarm.mean()),
                "gate/false_alarm_count": float(self.noisy_alarm.sum()),
                "gate/noisy_episodes": float(self.noisy_alarm.size),
                "gate/missed_failure": float(missed.sum() / bad.sum()) if bad.any() else float("nan"),
                "gate/missed_failure_count": float(missed.sum()),
                "gate/bad_novice_count": float(bad.sum()),
                "gate/bad_novice_episodes": float(bad.mean()),
                "gate/missed_failure_untrained": _rate(missed[0], bad[0]),
                "gate/missed_failure_bc": _rate(missed[1], bad[1]),
                "gate/expert_calls": float(self.expert_calls)}


def _rate(hits: np.ndarray, of: np.ndarray) -> float:
    return float(hits.sum() / of.sum()) if of.any() else float("nan")


def gate_quality(tube, metadata: dict, resolved, settings: GateQualitySettings | None = None, *,
                 noisy_ratios: np.ndarray | None = None) -> GateQuality:
    """False-alarm and missed-failure episodes of `tube` as a gate at `settings.beta_plus`.

    `noisy_ratios` (episodes, T): the noisy expert's per-step ratios of a `diagnose` already run at
    `settings.sigma` (its `episode_ratios`, NaN after an episode's end), so that they are not rolled out
    again; its expert calls are then that run's, not counted here.
    """
    import jax
    import jax.numpy as jnp

    from tubedagger.envs.registry import env_spec
    from tubedagger.envs.rollout import unroll
    from tubedagger.experiments.expert_tube import closed_loop_env, space_dim
    from tubedagger.experiments.tube_diagnosis import DiagnoseSettings, coordinates_fn, diagnose, tube_space
    from tubedagger.tube.tube import ratio

    settings = settings or GateQualitySettings()
    space = tube_space(metadata)
    if tube.dim != space_dim(resolved, space):
        raise ValueError(f"the tube has dim {tube.dim}, but the expert's {space} coordinates have "
                         f"{space_dim(resolved, space)}")
    env = closed_loop_env(resolved)
    horizon = tube.horizon
    noisy = noisy_ratios if noisy_ratios is not None else diagnose(tube, metadata, resolved, DiagnoseSettings(
        resets=1, episodes=settings.episodes, sigma=settings.sigma, beta_plus=settings.beta_plus,
        beta_minus=0.0, seed=settings.seed)).episode_ratios
    noisy = np.asarray(noisy)
    if noisy.ndim != 2 or noisy.shape[1] > horizon:
        raise ValueError(f"noisy_ratios has shape {noisy.shape}; allowed: (episodes, T) with T <= the tube's "
                         f"horizon {horizon} (a diagnose run's episode_ratios)")
    noisy_alarm = np.any(np.where(np.isfinite(noisy), noisy > settings.beta_plus, False), axis=1)

    novice, (untrained, trained), episode_key = loop_novices(resolved, settings, horizon)
    coordinates = coordinates_fn(space, env)
    spec = env_spec(resolved.env_name)
    solved = spec.solved_reward * horizon / spec.episode_length  # a shorter tube: the same reward rate

    @jax.jit
    def novice_episodes(tube, state, keys):  # the tube an argument: one compilation for tubes of one shape
        def one(k):
            def act(carry, env_state, live, t):
                action = jnp.clip(novice.action(state, env_state.obs), -1.0, 1.0)
                alarm = (live > 0) & (ratio(tube, t, coordinates(env_state, env_state.obs, action)) > settings.beta_plus)
                return carry, action, alarm

            steps = unroll(env, env.reset(k), act, jnp.arange(horizon), failures=True)[1]
            alarms, rewards, failed = steps.extra, steps.reward, steps.failed
            bad = (failed.sum() > 0) | (rewards.sum() < settings.bad_fraction * solved)
            return bad, alarms.any()

        return jax.vmap(one)(keys)

    keys = jax.random.split(episode_key, settings.episodes)
    results = [novice_episodes(tube, state, keys) for state in (untrained, trained)]
    return GateQuality(settings=settings, noisy_alarm=noisy_alarm,
                       novice_bad=np.stack([np.asarray(r[0]) for r in results]),
                       novice_alarm=np.stack([np.asarray(r[1]) for r in results]),
                       expert_calls=((0 if noisy_ratios is not None else settings.episodes) + settings.demos)
                       * horizon)


def loop_novices(resolved, settings: GateQualitySettings, horizon: int):
    """(novice, (untrained state, BC state), episode key): the two novices a tube gate is probed with.

    The untrained one is a fresh initialisation; the BC one is trained for `settings.train_steps` MSE steps on
    `settings.demos` deterministic expert demonstrations of `horizon` steps, as the loop's first iteration
    trains it. The episode key is apart from the keys both were made with.
    """
    import jax

    from tubedagger.envs.rollout import episode
    from tubedagger.experiments.expert_tube import closed_loop_env
    from tubedagger.loop.buffer import buffer_add, buffer_init
    from tubedagger.loop.config import LoopConfig
    from tubedagger.loop.novice import Novice, input_scaling

    env, expert = closed_loop_env(resolved), resolved.expert
    key = jax.random.fold_in(jax.random.PRNGKey(settings.seed), 0x67617465)  # "gate": apart from diagnose's keys
    demo_key, init_key, train_key, episode_key = jax.random.split(key, 4)
    policy = expert.policy(deterministic=True)
    demos = jax.jit(jax.vmap(lambda k: episode(env, policy, k, horizon)))(jax.random.split(demo_key, settings.demos))
    obs, actions = demos.obs.reshape(-1, expert.obs_size), demos.action.reshape(-1, expert.action_size)
    buffer = buffer_add(buffer_init(capacity=obs.shape[0], obs_size=expert.obs_size, action_size=expert.action_size),
                        obs, actions, demos.alive.reshape(-1) > 0)
    novice = Novice(obs_size=expert.obs_size, action_size=expert.action_size)
    choice = settings.obs_normalizer or LoopConfig().obs_normalizer
    if choice == "expert" and expert.normalizer is None:
        raise ValueError("obs_normalizer = 'expert' needs the expert's observation statistics, and this expert has "
                         "none; allowed for it: 'none' or 'demos'")
    stats = (expert.normalizer.mean, expert.normalizer.std) if choice == "expert" else None
    mean, std = input_scaling(choice, obs, demos.alive.reshape(-1) > 0, stats)
    untrained = novice.init(init_key, obs_mean=mean, obs_std=std)
    trained = jax.jit(lambda s, k: novice.train(s, k, buffer, steps=settings.train_steps, batch_size=256)[0])(
        untrained, train_key)
    return novice, (untrained, trained), episode_key
