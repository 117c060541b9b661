"""Helpers of the fail-safe tests (on sys.path as `tests_failsafe_helpers`)."""

import sys
import types

import jax
import jax.numpy as jnp

from tubedagger.experts import Expert, NetworkConfig


def random_expert(obs_size=4, action_size=2, seed=0, env="nav2d") -> Expert:
    """An untrained expert with random weights (as tests/experts/test_checkpoint.py)."""
    from brax.training.acme import running_statistics, specs

    network = NetworkConfig(obs_size=obs_size, action_size=action_size, policy_hidden_layer_sizes=(8, 8))
    normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    params = network.make_networks().policy_network.init(jax.random.PRNGKey(seed))
    return Expert(network=network, normalizer=normalizer, policy_params=params,
                  metadata={"env": env, "obs_size": obs_size, "action_size": action_size})


TINY_SWEEP = """name = "tiny"
env = "nav2d"
seeds = [0]
algorithms = ["tube", "bc"]
[thresholds]
tube = [[0.5, 0.8]]
[tube]
batch_size = 64
[loop]
iterations = 2
eval_episodes = 2
train_steps = 20
expert_episodes = 1
"""
"""A nav2d sweep of two groups (the tube's and BC's) that runs in seconds."""

sys.modules["tests_failsafe_helpers"] = types.SimpleNamespace(random_expert=random_expert, TINY_SWEEP=TINY_SWEEP)
