"""Experts: PPO training presets, checkpoints, loaders and the experts shipped with the package."""

from pathlib import Path

from tubedagger.experts.checkpoint import (
    CheckpointError,
    Expert,
    NetworkConfig,
    import_brax_pickle,
    load_expert,
    save_expert,
)
from tubedagger.experts.policy_expert import PolicyExpert
from tubedagger.experts.presets import PRESETS, PPOPreset, preset_for
from tubedagger.experts.train import evaluate_expert, expert_env, train_expert

SHIPPED_DIR = Path(__file__).parent / "shipped"
SHIPPED_EXPERTS = ("nav2d", "inverted_pendulum")
"""Envs with an expert inside the package (regenerate: `tubedagger train-expert ENV --out ...`)."""


def shipped_expert_path(env_name: str) -> Path:
    """Path of the expert shipped for `env_name`."""
    if env_name not in SHIPPED_EXPERTS:
        raise ValueError(f"no expert ships for {env_name!r}; shipped: {', '.join(SHIPPED_EXPERTS)}")
    return SHIPPED_DIR / env_name


def load_shipped_expert(env_name: str) -> Expert:
    """Load the expert shipped for `env_name`."""
    return load_expert(shipped_expert_path(env_name), env_name=env_name)


__all__ = [
    "CheckpointError", "Expert", "NetworkConfig", "PPOPreset", "PRESETS", "PolicyExpert", "SHIPPED_EXPERTS",
    "evaluate_expert", "expert_env", "import_brax_pickle", "load_expert", "load_shipped_expert",
    "preset_for", "save_expert", "shipped_expert_path", "train_expert",
]
