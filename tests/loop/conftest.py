"""Fixtures of the loop tests: shipped experts and a nav2d tube built from expert rollouts."""

import jax
import pytest
from loop_helpers import rollout_tube

from tubedagger.experts import load_shipped_expert


@pytest.fixture(scope="session")
def nav2d_expert():
    return load_shipped_expert("nav2d")


@pytest.fixture(scope="session")
def pendulum_expert():
    return load_shipped_expert("inverted_pendulum")


@pytest.fixture(scope="session")
def nav2d_tube(nav2d, nav2d_expert):
    """110 slices: the nav2d expert reaches the goal in about 90 steps."""
    return rollout_tube(nav2d, nav2d_expert, jax.random.PRNGKey(7), horizon=110)
