"""Helpers of the loop tests: tubes built from expert rollouts.

They stand in for GoTube's tubes (which another module builds): balls
around the mean of expert rollouts started on a sphere of radius r0 around
the nominal initial state, with radius mu times the largest sample distance,
as GoTube's r_t = mu * max distance with an identity metric.
"""

import jax
import jax.numpy as jnp
from brax.envs.base import Wrapper

from tubedagger.envs import nominal_state, reset_to, rollout_from
from tubedagger.loop.step import reset_seed
from tubedagger.tube import ball_tube


def rollout_tube(env, expert, key, *, horizon: int, samples: int = 32, r0: float = 0.1, mu: float = 1.1):
    """A ball tube (horizon slices) around `samples` expert rollouts from the sphere B(x0, r0)."""
    policy = expert.policy()
    x0 = nominal_state(env)
    direction = jax.random.normal(key, (samples, x0.shape[0]))
    starts = x0 + r0 * direction / jnp.linalg.norm(direction, axis=1, keepdims=True)

    def one(x, k):
        return rollout_from(env, policy, reset_to(env, x), k, horizon)[1].obs

    obs = jax.jit(jax.vmap(one))(starts, jax.random.split(key, samples))
    center = obs.mean(0)
    spread = jnp.linalg.norm(obs - center, axis=-1).max(0)
    return ball_tube(jnp.arange(horizon) * env.dt, center, mu * jnp.maximum(spread, 1e-3))


GOLDEN_CONFIG_FIELDS = dict(iterations=2, episode_length=60, eval_episodes=2, expert_episodes=1, train_steps=20,
                            batch_size=32, collect_episodes=2, obs_normalizer="expert")
"""The golden run's budget; it scaled the novice's inputs by the expert's statistics (the default then)."""
GOLDEN_SETUPS = {"tube": ("tube", {}), "lazy": ("lazy", {}), "lazy-distance": ("lazy-distance", {}),
                 "safe": ("safe", {}), "ensemble": ("ensemble-hysteresis", {}), "distance": ("distance", {}),
                 "dagger": ("dagger", {"schedule": "exponential"}), "bc": ("bc", {}), "hg": ("hg", {}),
                 "thrifty": ("thrifty", {"critic_steps": 20})}
"""Golden name -> (algorithm, options): the settings of the golden run where a default changed on purpose since
(issue 11: DAgger's linear schedule, Menda et al.'s independent ensemble thresholds)."""


class SeededReset(Wrapper):
    """reset(key) = env.reset(PRNGKey(the host driver's seed of key)): the reset a host env with
    `reset(seed=s) = env.reset(PRNGKey(s))` makes (test_drivers_agree's `BraxAsHostEnv`), traced. The golden
    run resets through it, so that the host driver's run of the same keys can be checked against the golden
    numbers without compiling the loop a second time."""

    def reset(self, rng):
        return self.env.reset(jax.random.PRNGKey(reset_seed(rng)))


def golden_config(algorithm):
    """The golden run's loop config for `algorithm` (an `Algorithm`): the budget, nav2d's solved reward."""
    from tubedagger.envs.registry import env_spec
    from tubedagger.loop import LoopConfig

    return algorithm.loop_config(LoopConfig(**GOLDEN_CONFIG_FIELDS, solved_reward=env_spec("nav2d").solved_reward))


def golden_tube(env, expert):
    return rollout_tube(env, expert, jax.random.PRNGKey(7), horizon=60)


def golden_metrics(name: str, env, expert, tube) -> dict:
    """The golden run of one gate on nav2d (`env`, reset through `SeededReset`): fixed key 3, the gate's
    default parameters; metrics as numpy."""
    from tubedagger.loop import RunParams, get_algorithm, make_run

    algorithm_name, options = GOLDEN_SETUPS[name]
    algorithm = get_algorithm(algorithm_name)
    gate = algorithm.make_gate(options, tube=tube if algorithm.needs_tube else None)
    run = jax.jit(make_run(SeededReset(env), expert, gate=gate, config=golden_config(algorithm)))
    return jax.device_get(run(jax.random.PRNGKey(3), RunParams(gate=algorithm.default_params())))
