"""A compiled (Brax-API) env behind Gymnasium's reset/step API, so that the host commands step it from Python.

    env = compiled_host_env("nav2d")            # any name of `tubedagger.envs.registry`
    obs, _ = env.reset(seed=3)                  # = make_env("nav2d").reset(PRNGKey(3))
    obs, reward, terminated, truncated, _ = env.step(np.zeros(2, np.float32))

`host-run`, `host-collect` and `play` take a registered env's name where they
take a Gymnasium id (`host.spaces.make_gym_env`): `host-run nav2d OUT
--expert browser` puts a person at the teleop page of nav2d. The env is
`make_env(name)` (its default episode length, Brax's `EpisodeWrapper`), one
env stepped by two jitted calls, `reset` and `step`:

* `reset(seed=s)` is `env.reset(PRNGKey(s))`, the reset the compiled loop
  makes when it draws the same seed (`loop.step.reset_seed`), so the host
  driver and the compiled loop run the same episodes
  (`tests/loop/test_drivers_agree.py`); `seed=None` draws one from the env's
  generator;
* `step` reports a done that is a failure (`envs.protocol.failure`: not a
  success, not the time limit) as `terminated`, any other done (nav2d's
  goal, the episode length) as `truncated`;
* both calls are compiled when the env is made, so that no paced step (a
  person at the teleop page) waits for a compile;
* the action space is Brax's box [-1, 1]^a, the observation space an
  unbounded float32 box; `spec` holds the registry's episode length
  (`max_episode_steps`) and solved reward (`reward_threshold`), which the
  host driver takes as it takes a Gymnasium env's TimeLimit.

`name` is the registry's name (`registry_name`): experts that ship for it
(`host.experts:shipped_expert`) and the teleop page's scene
(`envs.picture.EnvPicture.scene`) find it there.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces


def registered_env_name(env_id: str) -> str | None:
    """The registry name `env_id` stands for ('nav2d', or 'module:name' of a module that registers it), else
    None (a Gymnasium id). The module of a 'module:name' is imported by the caller (`host.spaces.make_gym_env`);
    plain Gymnasium ids ('InvertedPendulum-v5') are no Python identifiers and never import the registry."""
    name = env_id.split(":", 1)[1] if ":" in env_id else env_id
    if not name.isidentifier():
        return None
    from tubedagger.envs.registry import registered_names

    return name if name in registered_names() else None


def compiled_host_env(name: str, **kwargs) -> "CompiledHostEnv":
    """`CompiledHostEnv` of `make_env(name, **kwargs)`; ValueError (the registry's) for an unknown name."""
    from tubedagger.envs.registry import env_spec, make_env

    spec = env_spec(name)
    return CompiledHostEnv(make_env(name, **kwargs), name=name, episode_length=spec.episode_length,
                           solved_reward=spec.solved_reward)


class CompiledHostEnv(gymnasium.Env):
    """One Brax-API env stepped on the host (see the module docstring).

    Attributes:
      env: the compiled env (a Brax `Env`, wrappers included).
      state: its Brax `State` after the last reset or step (None before the first reset).
      registry_name: the registry's name of the env, or None for an env given by hand.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env, *, name: str | None = None, episode_length: int | None = None,
                 solved_reward: float | None = None):
        import jax
        import jax.numpy as jnp

        from tubedagger.envs.protocol import failure

        self.env, self.registry_name = env, name
        size = int(env.observation_size)
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (int(env.action_size),), np.float32)
        if name is not None:
            self.spec = gymnasium.envs.registration.EnvSpec(
                id=name, entry_point="tubedagger.host.compiled_env:compiled_host_env", kwargs={"name": name},
                max_episode_steps=episode_length, reward_threshold=solved_reward)
        def strong(state):  # the reset's and the step's states alike (no weak types): the step compiles once
            return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=x.dtype), state)

        self._jnp = jnp
        self._reset = jax.jit(lambda seed: strong(env.reset(jax.random.PRNGKey(seed))))
        self._step = jax.jit(lambda state, action: (lambda s: (s, failure(env, s)))(strong(env.step(state, action))))
        # Compiled now: a paced episode's first step (a person at the teleop page) never waits for it.
        jax.block_until_ready(self._step(self._reset(jnp.uint32(0)), jnp.zeros(self.action_space.shape, jnp.float32)))
        self.state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**32))
        self.state = self._reset(self._jnp.asarray(seed, self._jnp.uint32))
        return np.asarray(self.state.obs), {}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("step before reset: call env.reset(seed=...) first")
        self.state, failed = self._step(self.state, self._jnp.asarray(action, self._jnp.float32))
        done, failed = bool(self.state.done > 0), bool(failed > 0)
        return np.asarray(self.state.obs), float(self.state.reward), done and failed, done and not failed, {}
