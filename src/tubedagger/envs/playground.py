"""MuJoCo Playground envs as tubedagger envs: one adapter and one `register_env` call per env.

    from tubedagger.envs.playground import register_playground_env

    spec = register_playground_env("WalkerWalk", solved_reward=700.0)  # registered as "playground_WalkerWalk"
    env = make_env(spec.name)                                         # a Brax Env: PPO, tubes, the loop

(`playground_CartpoleBalance` is registered already, through the package's entry point: `register_known`.)

Playground (`pip install playground==0.2.0`; its `warp-lang` requirement is only needed for the Warp
backend, see docs/envs.md) builds MJX envs whose state is a `mujoco_playground.State(data, obs, reward, done,
metrics, info)`. `PlaygroundEnv` presents one as a Brax `Env`: the state's `data` (an `mjx.Data`) becomes
Brax's `pipeline_state`, so Brax's wrappers and PPO, the tube builder and the DAgger loop run it unchanged.
It implements the env protocol (`envs.protocol`) over MuJoCo's generalised coordinates:

| member | value |
|---|---|
| `state_sizes()` | (nq, nv) of the MuJoCo model |
| `physical_parts(data)` | (data.qpos, data.qvel) |
| `nominal_state()` | (qpos0, 0): the model's reference pose at rest |
| `reset_to(x, key)` | the env's reset under `key` with qpos, qvel = x (free/ball quaternions normalised), forward kinematics run and the observation recomputed by the env's own `_get_obs` |
| `success(state)` | 0: a DM Control task has no goal state, every early done is a failure |

`render` draws MJX states with Playground's renderer, so `tubedagger play --figure` makes its GIF.
Only envs with vector observations are accepted (a vision env's dict of pixels is refused by name). The
MJX implementation defaults to "jax", which runs on every device; pass `config_overrides={"impl": "warp"}`
for Warp on a GPU.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from tubedagger.envs.protocol import normalise_quaternions, quaternion_starts

INSTALL = "pip install 'playground==0.2.0'"
"""What to install for these envs (docs/envs.md says why without its Warp requirement)."""
PREFIX = "playground_"
"""Registered names are PREFIX + Playground's own name (`playground_CartpoleBalance`)."""


class PlaygroundEnv(Env):
    """A Playground `MjxEnv` as a Brax `Env` with the physical-state protocol (see the module docstring).

    `env` needs the `MjxEnv` members the adapter reads: `reset`, `step`, `mj_model`, `mjx_model`, `dt`,
    `action_size` and `_get_obs(data, info)`; its state is a dataclass of Playground's six fields.

    `registry_name`: the name it is registered under (`envs.registry.env_name_of` reads it: every Playground
    env is this one class).
    """

    def __init__(self, env, *, registry_name: str | None = None):
        self.env = env
        self.registry_name = registry_name
        model = env.mj_model
        self._nq, self._nv = int(model.nq), int(model.nv)
        self._qpos0 = np.asarray(model.qpos0, np.float32)
        self._quaternions = quaternion_starts(model.jnt_type, model.jnt_qposadr)
        template = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        self._state_type = type(template)  # Playground's State (any dataclass of its six fields will do)
        obs = template.obs
        if not hasattr(obs, "shape") or len(obs.shape) != 1:
            raise ValueError(f"Playground env {type(env).__name__} observes {jax.tree_util.tree_map(np.shape, obs)}; "
                             "allowed: envs with one observation vector (no vision envs)")
        self._obs_size = int(obs.shape[0])

    observation_size = property(lambda self: self._obs_size)
    action_size = property(lambda self: int(self.env.action_size))
    backend = property(lambda self: "mjx")
    dt = property(lambda self: float(self.env.dt))
    """Control time step in seconds (Playground's ctrl_dt)."""

    def reset(self, rng: jax.Array) -> State:
        return _to_brax(self.env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        own = self._state_type(data=state.pipeline_state, obs=state.obs, reward=state.reward, done=state.done,
                               metrics=state.metrics, info=state.info)
        return _to_brax(self.env.step(own, action))

    # the env protocol (tubedagger.envs.protocol)
    def state_sizes(self) -> tuple[int, int]:
        return self._nq, self._nv

    def physical_parts(self, pipeline_state) -> tuple[jax.Array, jax.Array]:
        return pipeline_state.qpos, pipeline_state.qvel

    def nominal_state(self) -> jax.Array:
        return jnp.concatenate([jnp.asarray(self._qpos0), jnp.zeros(self._nv, jnp.float32)])

    def reset_to(self, x: jax.Array, key: jax.Array) -> State:
        from mujoco import mjx

        template = self.env.reset(key)
        qpos = normalise_quaternions(jnp.asarray(x[:self._nq], jnp.float32), self._quaternions)
        data = template.data.replace(qpos=qpos, qvel=jnp.asarray(x[self._nq:], jnp.float32))
        data = mjx.forward(self.env.mjx_model, data)
        # Playground's envs compute their observation in `_get_obs(data, info)` (reset and step both call it).
        return _to_brax(template.replace(data=data, obs=self.env._get_obs(data, template.info)))

    def success(self, state: State) -> jax.Array:
        return jnp.zeros_like(state.done)

    def render(self, pipeline_states, height: int = 240, width: int = 320) -> list[np.ndarray]:
        """(height, width, 3) frames of a list of MJX Data, drawn by Playground's own renderer (what
        `tubedagger play --figure` calls, as for Brax's envs)."""
        from types import SimpleNamespace

        return list(self.env.render([SimpleNamespace(data=d) for d in pipeline_states], height=height, width=width))


def _to_brax(state) -> State:
    return State(pipeline_state=state.data, obs=state.obs, reward=state.reward, done=state.done,
                 metrics=state.metrics, info=state.info)


def _playground_registry():
    try:
        from mujoco_playground import registry
    except ImportError as error:
        raise ImportError(f"MuJoCo Playground is not installed ({error}); install it with: {INSTALL}") from None
    return registry


def playground_factory(playground_name: str, *, registry_name: str | None = None,
                       config_overrides: dict[str, Any] | None = None):
    """A factory `() -> PlaygroundEnv` of Playground's env `playground_name` (impl "jax" unless overridden).

    ValueError naming the allowed names for a name Playground does not have.
    """
    registry = _playground_registry()
    if playground_name not in registry.ALL_ENVS:
        raise ValueError(f"Playground has no env {playground_name!r}; allowed: {', '.join(sorted(registry.ALL_ENVS))}")
    overrides = {"impl": "jax", **(config_overrides or {})}

    def factory() -> PlaygroundEnv:
        return PlaygroundEnv(registry.load(playground_name, config_overrides=overrides), registry_name=registry_name)

    return factory


PPO_FIELDS = ("num_timesteps", "num_evals", "reward_scaling", "episode_length", "normalize_observations",
              "action_repeat", "unroll_length", "num_minibatches", "num_updates_per_batch", "discounting",
              "learning_rate", "entropy_cost", "num_envs", "batch_size")
"""Fields of Playground's published Brax PPO configs that `experts.presets.PPOPreset` has too."""


def published_ppo(playground_name: str) -> dict:
    """Playground's published Brax PPO hyperparameters of an env (`mujoco_playground.config.*_params.
    brax_ppo_config`) as `PPOPreset` fields, with its network widths where the config sets them."""
    from mujoco_playground._src import dm_control_suite, locomotion
    from mujoco_playground.config import dm_control_suite_params, locomotion_params, manipulation_params

    suite = (dm_control_suite_params if playground_name in dm_control_suite.ALL_ENVS else
             locomotion_params if playground_name in locomotion.ALL_ENVS else manipulation_params)
    config = suite.brax_ppo_config(playground_name)
    preset = {field: config[field] for field in PPO_FIELDS if field in config}
    network = config.get("network_factory", {})
    for field in ("policy_hidden_layer_sizes", "value_hidden_layer_sizes"):
        if field in network:
            preset[field] = tuple(network[field])
    preset["source"] = f"MuJoCo Playground's published Brax PPO config ({suite.__name__}.brax_ppo_config)"
    return preset


def register_playground_env(playground_name: str, *, solved_reward: float, name: str | None = None,
                            episode_length: int | None = None, config_overrides: dict[str, Any] | None = None,
                            replace: bool = False, solved_source: str = "user"):
    """Register Playground's env `playground_name` (e.g. "CartpoleBalance") and return its `EnvSpec`.

    `name`: the registered name (default PREFIX + `playground_name`); `episode_length`: default the env's
    own (`episode_length` of its Playground config); `solved_reward`: the return that counts as solved
    (Playground states none; yours to choose). `train_expert` trains it with Playground's published PPO
    config (`published_ppo`). Errors as `register_env`'s, and the allowed names for an unknown Playground env.
    """
    from tubedagger.envs.registry import register_env

    name = name or PREFIX + playground_name
    factory = playground_factory(playground_name, registry_name=name, config_overrides=config_overrides)
    if episode_length is None:
        episode_length = int(_playground_registry().get_default_config(playground_name).episode_length)
    return register_env(name, factory, solved_reward=solved_reward, episode_length=episode_length,
                        replace=replace, solved_source=solved_source, ppo_preset=published_ppo(playground_name))


KNOWN = {"CartpoleBalance": 800.0, "PointMass": 800.0}
"""The Playground envs every command knows by name when Playground is installed (`register_known`), with
their solved return: provisional, 80% of the 1000 an episode earns at the goal for every step (DM Control's
rewards are at most 1 per step; the pole upright and centred, the point on its target). Both are solved by
an analytic expert (`experts.analytic`); its returns are in docs/envs.md."""


def register_known() -> None:
    """Register every env of KNOWN (as PREFIX + name) if Playground is installed; otherwise nothing.

    The entry point `playground` of the group `tubedagger.envs` (pyproject.toml): the command line calls it
    on the first env name it does not know, and `tubedagger envs` lists what it registered.
    """
    try:
        _playground_registry()
    except ImportError:
        return
    for playground_name, solved in KNOWN.items():
        register_playground_env(playground_name, solved_reward=solved, solved_source="provisional", replace=True)


__all__ = ["INSTALL", "KNOWN", "PREFIX", "PlaygroundEnv", "playground_factory", "published_ppo", "register_known",
           "register_playground_env"]
