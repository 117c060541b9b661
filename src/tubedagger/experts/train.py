"""Train an expert with Brax's PPO and save it as a checkpoint."""

from __future__ import annotations

import dataclasses
import functools
import platform
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from tubedagger.envs.registry import env_spec, make_env
from tubedagger.envs.rollout import episode_returns
from tubedagger.envs.state import observation_size
from tubedagger.experts.checkpoint import Expert, NetworkConfig, save_expert
from tubedagger.experts.presets import PPOPreset, preset_for
from tubedagger.io_utils import check_output


def _check_count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} = {value!r}; allowed: an integer >= {minimum}")
    return value

ProgressFn = Callable[[int, dict], None]
"""Called outside jit with (env steps so far, metrics) after each PPO evaluation."""


def expert_env(expert: Expert, *, episode_length: int | None = -1):
    """The env an expert was trained on, rebuilt from its metadata."""
    meta = expert.metadata
    if not meta.get("env"):
        raise ValueError("expert metadata names no env; build the env yourself and call expert.check_env(env)")
    backend = meta.get("backend") if env_spec(meta["env"]).backends else None
    env = make_env(meta["env"], backend=backend, obs_mask=meta.get("obs_mask"), episode_length=episode_length)
    expert.check_env(env)
    return env


def evaluate_expert(expert: Expert, *, episodes: int = 16, seed: int = 0, env=None) -> np.ndarray:
    """Returns, shape (episodes,), of the deterministic policy from the env's reset distribution.

    ValueError unless `episodes` is an integer >= 1 and `seed` one >= 0.
    """
    _check_count("episodes", episodes, 1)
    _check_count("seed", seed, 0)
    env = env or expert_env(expert)
    steps = int(env.episode_length) if hasattr(env, "episode_length") else env_spec(expert.env_name).episode_length
    policy = expert.policy(deterministic=True)
    run = jax.jit(lambda key: episode_returns(env, policy, key, episodes, steps))
    return np.asarray(run(jax.random.PRNGKey(seed)))


def _versions() -> dict:
    import brax
    import flax

    return {
        "jax": jax.__version__,
        "brax": brax.__version__,
        "flax": flax.__version__,
        "python": platform.python_version(),
    }


def train_expert(
    env_name: str,
    out_dir: str | Path,
    *,
    preset: PPOPreset | None = None,
    seed: int = 0,
    backend: str | None = None,
    obs_mask: str | None = None,
    eval_episodes: int = 16,
    overwrite: bool = False,
    progress_fn: ProgressFn | None = None,
) -> tuple[Path, Expert]:
    """Train a PPO expert for `env_name` and save it at `out_dir`.

    Every argument and the output directory are checked before training
    starts (an existing one is refused unless `overwrite`, a missing parent
    folder always) and the checkpoint is written atomically at the end. The saved
    metadata records the deterministic evaluation return over `eval_episodes`
    episodes, the training time and every version involved.
    """
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    env_spec(env_name)
    _check_count("seed", seed, 0)
    _check_count("eval_episodes (--eval-episodes)", eval_episodes, 1)
    check_output(out_dir, kind="folder", overwrite=overwrite, what="checkpoint folder")
    preset = preset or preset_for(env_name)
    if not isinstance(preset, PPOPreset):
        raise ValueError(f"preset = {preset!r}; allowed: a PPOPreset")
    env = make_env(env_name, backend=backend, obs_mask=obs_mask, episode_length=None)
    network_factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=preset.policy_hidden_layer_sizes,
        value_hidden_layer_sizes=preset.value_hidden_layer_sizes,
    )
    start = time.monotonic()
    _, params, _ = ppo.train(
        environment=env,
        **preset.ppo_kwargs(),
        seed=seed,
        deterministic_eval=True,
        network_factory=network_factory,
        progress_fn=progress_fn or (lambda step, metrics: None),
    )
    train_seconds = time.monotonic() - start
    network = NetworkConfig(
        obs_size=observation_size(env),
        action_size=int(env.action_size),
        policy_hidden_layer_sizes=tuple(preset.policy_hidden_layer_sizes),
        normalize_observations=preset.normalize_observations,
    )
    metadata = {
        "env": env_name,
        "backend": env_spec(env_name).backend(backend),
        "obs_mask": obs_mask,
        "obs_size": network.obs_size,
        "action_size": network.action_size,
        "seed": seed,
        "preset": dataclasses.asdict(preset),
        "train_seconds": round(train_seconds, 1),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "versions": _versions(),
    }
    expert = Expert(network=network, normalizer=params[0], policy_params=params[1], metadata=metadata)
    returns = evaluate_expert(expert, episodes=eval_episodes, seed=seed + 1)
    metadata["eval_reward"] = {"mean": float(returns.mean()), "std": float(returns.std()), "episodes": eval_episodes}
    path = save_expert(expert, out_dir, overwrite=overwrite)
    return path, expert
