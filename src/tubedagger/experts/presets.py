"""PPO presets per environment.

The Brax-task presets are the hyperparameters Brax publishes for its PPO
(`brax/training/agents/ppo` as used in Brax's training notebook); hopper and
walker2d have no published PPO preset (Brax's notebook trains them with SAC),
so theirs follow the closest published ones (halfcheetah-like unrolls). The
nav2d preset is ours, sized to train on two CPU cores in under a minute.
"""

from __future__ import annotations

import dataclasses
import math

from tubedagger.envs.registry import env_spec

_COUNTS = ("num_timesteps", "num_evals", "episode_length", "action_repeat", "unroll_length", "num_minibatches",
           "num_updates_per_batch", "num_envs", "batch_size", "num_eval_envs")
_FLOATS = {"reward_scaling": (0.0, math.inf, "> 0"), "discounting": (0.0, 1.0, "in (0, 1]"),
           "learning_rate": (0.0, math.inf, "> 0"), "entropy_cost": (None, math.inf, ">= 0")}
CLI_NAMES = {"num_timesteps": "--timesteps", "num_envs": "--num-envs"}
"""The `tubedagger train-expert` option behind a preset field, where there is one."""


def _name(field: str) -> str:
    return f"{field} ({CLI_NAMES[field]})" if field in CLI_NAMES else field


@dataclasses.dataclass(frozen=True, kw_only=True)
class PPOPreset:
    """Arguments of `brax.training.agents.ppo.train` (see its docstring)."""

    num_timesteps: int
    """Total environment steps."""
    num_evals: int = 20
    """Evaluations during training (each one is a progress update)."""
    reward_scaling: float = 10.0
    episode_length: int = 1000
    normalize_observations: bool = True
    action_repeat: int = 1
    unroll_length: int = 5
    num_minibatches: int = 32
    num_updates_per_batch: int = 4
    discounting: float = 0.97
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    num_envs: int = 2048
    batch_size: int = 1024
    num_eval_envs: int = 128
    policy_hidden_layer_sizes: tuple[int, ...] = (32, 32, 32, 32)
    """Policy MLP widths (Brax's default, also the paper's experts)."""
    value_hidden_layer_sizes: tuple[int, ...] = (256, 256, 256, 256, 256)
    """Value MLP widths (Brax's default)."""
    source: str = "Brax's published PPO hyperparameters"

    def __post_init__(self):
        for field in _COUNTS:
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"PPO preset {_name(field)} = {value!r}; allowed: an integer >= 1")
        for field, (low, high, allowed) in _FLOATS.items():
            value = getattr(self, field)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if ok and low is None:
                ok = value >= 0
            elif ok:
                ok = low < value <= high
            if not ok:
                raise ValueError(f"PPO preset {field} = {value!r}; allowed: a number {allowed}")
        if not isinstance(self.normalize_observations, bool):
            raise ValueError(f"PPO preset normalize_observations = {self.normalize_observations!r}; allowed: "
                             "true or false")
        for field in ("policy_hidden_layer_sizes", "value_hidden_layer_sizes"):
            sizes = getattr(self, field)
            if not isinstance(sizes, (tuple, list)) or not sizes or not all(
                    isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in sizes):
                raise ValueError(f"PPO preset {field} = {sizes!r}; allowed: a list of integers >= 1")
        # Brax's PPO splits each batch of batch_size * num_minibatches transitions over the envs.
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(f"PPO preset {_name('num_envs')} = {self.num_envs}; allowed: a divisor of "
                             f"batch_size * num_minibatches = {self.batch_size * self.num_minibatches}")
        if self.num_timesteps < self.steps_per_update:
            raise ValueError(f"PPO preset {_name('num_timesteps')} = {self.num_timesteps}; allowed: at least one "
                             f"PPO update, batch_size * unroll_length * num_minibatches * action_repeat = "
                             f"{self.steps_per_update} env steps (fewer would save an untrained expert)")

    @property
    def steps_per_update(self) -> int:
        """Env steps of one PPO training step (Brax's env_step_per_training_step)."""
        return self.batch_size * self.unroll_length * self.num_minibatches * self.action_repeat

    def ppo_kwargs(self) -> dict:
        """The keyword arguments that go to `ppo.train` as they are."""
        skip = {"policy_hidden_layer_sizes", "value_hidden_layer_sizes", "source"}
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in skip}


_OURS = "tubedagger's own choice"

PRESETS: dict[str, PPOPreset] = {
    "nav2d": PPOPreset(
        num_timesteps=2_500_000, num_evals=10, reward_scaling=0.1, episode_length=200, unroll_length=20,
        num_minibatches=8, num_updates_per_batch=4, discounting=0.99, learning_rate=1e-3, entropy_cost=1e-3,
        num_envs=256, batch_size=256, value_hidden_layer_sizes=(64, 64, 64), source=_OURS,
    ),
    "inverted_pendulum": PPOPreset(num_timesteps=2_000_000),
    "inverted_double_pendulum": PPOPreset(num_timesteps=20_000_000),
    "ant": PPOPreset(num_timesteps=50_000_000, num_evals=10, num_envs=4096, batch_size=2048),
    "halfcheetah": PPOPreset(
        num_timesteps=50_000_000, reward_scaling=1.0, unroll_length=20, num_updates_per_batch=8,
        discounting=0.95, entropy_cost=1e-3, batch_size=512,
    ),
    "humanoid": PPOPreset(
        num_timesteps=50_000_000, num_evals=10, reward_scaling=0.1, unroll_length=10, num_updates_per_batch=8,
        entropy_cost=1e-3,
    ),
    "humanoidstandup": PPOPreset(
        num_timesteps=100_000_000, reward_scaling=0.1, unroll_length=15, num_updates_per_batch=8,
        learning_rate=6e-4,
    ),
    "pusher": PPOPreset(
        num_timesteps=50_000_000, reward_scaling=5.0, unroll_length=30, num_minibatches=16,
        num_updates_per_batch=8, discounting=0.95, batch_size=512,
    ),
    "reacher": PPOPreset(
        num_timesteps=50_000_000, reward_scaling=5.0, action_repeat=4, unroll_length=50,
        num_updates_per_batch=8, discounting=0.95, entropy_cost=1e-3, batch_size=256,
    ),
    "hopper": PPOPreset(
        num_timesteps=50_000_000, reward_scaling=1.0, unroll_length=20, num_updates_per_batch=8,
        discounting=0.99, entropy_cost=1e-3, batch_size=512, source=_OURS + " (no published Brax PPO preset)",
    ),
    "walker2d": PPOPreset(
        num_timesteps=50_000_000, reward_scaling=1.0, unroll_length=20, num_updates_per_batch=8,
        discounting=0.99, entropy_cost=1e-3, batch_size=512, source=_OURS + " (no published Brax PPO preset)",
    ),
}


GENERIC_PRESET = PPOPreset(num_timesteps=2_000_000, source=_OURS + " (generic: an env registered without a preset)")
"""The preset of an env that has none: Brax's PPO defaults above, 2M steps."""


def preset_for(env_name: str, **overrides) -> PPOPreset:
    """The preset of an env, with fields replaced by `overrides` (None values are ignored).

    An env registered with published hyperparameters (`register_env(..., ppo_preset=)`, e.g. a MuJoCo
    Playground env's) gets those; any other registered env gets `GENERIC_PRESET` at its episode length,
    and its `num_timesteps` wants setting (`--timesteps`).
    """
    spec = env_spec(env_name)
    preset = PRESETS.get(env_name)
    if preset is None and spec.ppo_preset is not None:
        known = {f.name for f in dataclasses.fields(PPOPreset)}
        unknown = sorted(set(spec.ppo_preset) - known)
        if unknown:
            raise ValueError(f"env {env_name!r}: its ppo_preset has no PPOPreset field {unknown[0]!r}; allowed: "
                             f"{', '.join(sorted(known))}")
        preset = PPOPreset(**spec.ppo_preset)
    if preset is None:
        preset = dataclasses.replace(GENERIC_PRESET, episode_length=spec.episode_length)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    known = {f.name for f in dataclasses.fields(PPOPreset)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown PPO preset fields {sorted(unknown)}; allowed: {', '.join(sorted(known))}")
    return dataclasses.replace(preset, **overrides)
