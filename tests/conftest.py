"""Shared fixtures: the two cheap envs of the default suite, built once per session."""

import atexit
import contextlib
import io
import os
import shutil
import tempfile

import jax
import pytest

# The suite shares compiled programs through JAX's persistent cache in a folder of its own, made
# afresh for each session (never the user's home cache, never kept): tests that build the same env, tube
# or loop program (in this process, or in the subprocesses of the CLI and fail-safe tests, which inherit
# the variable) then compile it once. TUBEDAGGER_TEST_CACHE=off compiles everything afresh.
if os.environ.get("TUBEDAGGER_TEST_CACHE", "on").lower() == "off":
    os.environ["TUBEDAGGER_COMPILATION_CACHE"] = "off"
else:
    _CACHE = tempfile.mkdtemp(prefix="tubedagger-test-cache-")
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
    os.environ["TUBEDAGGER_COMPILATION_CACHE"] = _CACHE
    from tubedagger.compile_cache import enable_compilation_cache

    enable_compilation_cache()

with contextlib.redirect_stdout(io.StringIO()):  # mujoco.mjx prints "Failed to import warp" (its GPU backend)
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
