"""Shared fixtures: the two cheap envs of the default suite, built once per session."""

import os

import jax
import pytest

# In-process CLI tests must not write JAX's compilation cache into the user's home.
os.environ["TUBEDAGGER_COMPILATION_CACHE"] = "off"

from tubedagger.envs import make_env


@pytest.fixture(scope="session")
def nav2d():
    return make_env("nav2d")


@pytest.fixture(scope="session")
def pendulum():
    return make_env("inverted_pendulum")


@pytest.fixture
def key():
    return jax.random.PRNGKey(0)
