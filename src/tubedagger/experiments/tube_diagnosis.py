"""How a tube meets the states the loop visits, measured before the loop runs.

    diagnosis = diagnose(tube, metadata, resolved)     # resets inside slice 0, noisy expert episodes
    diagnosis.summary()                                # {"diagnose/reset_inside": ..., ...}

`diagnose(tube, metadata, resolved, settings=DiagnoseSettings())` gives the
fraction of reset states inside slice 0 (at beta_plus and at 1) and the
ratio along noisy expert episodes (the executed action a* + sigma N(0, I),
clipped, as the loop's supervisor mode executes it): how often the noisy
expert alone would trigger a take-over, and how often it could then never
hand back at beta_minus. Any tube over an env's observations, observations
+ actions or physical state can be diagnosed, whichever source built it
(`experiments.tube_sources`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from tubedagger.experiments.expert_tube import ResolvedExpert, closed_loop_env, space_dim
from tubedagger.loop.config import DEFAULT_SIGMA


@dataclasses.dataclass(frozen=True, kw_only=True)
class DiagnoseSettings:
    """How `diagnose` probes a tube; sigma and the betas default to the loop's defaults (HParams)."""

    resets: int = 1000
    """Reset states drawn for the slice-0 check."""
    episodes: int = 64
    """Noisy expert episodes (0: skip them)."""
    sigma: float = DEFAULT_SIGMA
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
    from tubedagger.tube.tube import ENV_COORDINATES, SPACE_OF

    coordinates = metadata.get("coordinates")
    coordinates = ENV_COORDINATES.get(coordinates, coordinates)  # recorded tubes say "obs" / "obs+action"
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


def diagnose(tube, metadata: dict, resolved: ResolvedExpert, settings: DiagnoseSettings | None = None) -> Diagnosis:
    """Ratios of the env's reset states at slice 0 and along noisy expert episodes (see the module docstring)."""
    import jax
    import jax.numpy as jnp

    from tubedagger.envs.rollout import noisy_expert_action, unroll
    from tubedagger.tube.tube import ratio

    settings = settings or DiagnoseSettings()
    space = tube_space(metadata)
    env, expert = closed_loop_env(resolved), resolved.expert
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

                def act(carry, state, alive, inputs):
                    t, eps = inputs
                    proposal = policy(state.obs, k)
                    action = noisy_expert_action(proposal, settings.sigma * eps, low=settings.action_low,
                                                 high=settings.action_high)
                    # An obs+action tube's y_t holds the policy's own action (`tube.systems.env_rollout`), as the
                    # gate compares the proposal, not the executed noisy action.
                    value = jnp.where(alive > 0, ratio(tube, t, coordinates(state, state.obs, proposal)), jnp.nan)
                    return carry, action, value

                return unroll(env, env.reset(reset_k), act, (jnp.arange(horizon), noise))[1].extra

            return jax.vmap(one)(keys)

        episodes = np.asarray(episode_ratios(tube, jax.random.split(episode_key, settings.episodes)))
    return Diagnosis(settings=settings, reset_ratios=resets, episode_ratios=episodes)
