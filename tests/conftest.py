"""Shared fixtures: the two cheap envs of the default suite, built once per session."""

import atexit
import contextlib
import io
import os
import shutil
import tempfile

# The suite compiles at the command line's XLA level (`programs.cache.use_fast_compile`: LLVM level 1), here
# and, through XLA_FLAGS, in the subprocesses it starts, so that its goldens are the numbers the command
# prints. XLA reads the flag when jaxlib loads: before `import jax`.
from tubedagger.programs.cache import use_fast_compile  # noqa: E402  (imports no jax)

assert use_fast_compile(), f"the suite compiles at LLVM level 1; XLA_FLAGS asks otherwise: {os.environ['XLA_FLAGS']}"

import jax  # noqa: E402
import pytest  # noqa: E402

# The suite shares compiled programs through JAX's persistent cache in a folder of its own, made
# afresh for each session (never the user's home cache, never kept). The folder is made by the process that
# starts first (pytest's controller under xdist) and named to the workers and to the subprocesses of the CLI
# and fail-safe tests through TUBEDAGGER_TEST_CACHE_DIR, which they inherit: a program that tests in two
# workers build (an env, a tube, a loop) then compiles once per session, not once per worker. Only the
# process that made the folder removes it. TUBEDAGGER_TEST_CACHE=off compiles everything afresh.
_SHARED = "TUBEDAGGER_TEST_CACHE_DIR"
if os.environ.get("TUBEDAGGER_TEST_CACHE", "on").lower() == "off":
    os.environ["TUBEDAGGER_COMPILATION_CACHE"] = "off"
else:
    if not os.environ.get(_SHARED):
        os.environ[_SHARED] = tempfile.mkdtemp(prefix="tubedagger-test-cache-")
        atexit.register(shutil.rmtree, os.environ[_SHARED], ignore_errors=True)
    os.environ["TUBEDAGGER_COMPILATION_CACHE"] = os.environ[_SHARED]
    from tubedagger.programs.cache import enable_compilation_cache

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
