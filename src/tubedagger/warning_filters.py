"""Warning filters: the known-harmless messages of our dependencies silenced, and only those.

`quiet_third_party()` is what the `tubedagger` command runs before a command; `tubedagger.quiet()` offers it to
scripts. Nothing heavy is imported here (mujoco and mujoco.mjx are hooked on their first import).
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.util
import io
import re
import sys
import warnings
from typing import Callable

NOISY_WARNINGS: tuple[tuple[type[Warning], str], ...] = (
    # brax.io.mjcf, on every Brax env built: Brax's own notice about its maintenance.
    (UserWarning, r"Brax System, piplines and environments are not actively being maintained"),
    # jaxopt (imported by brax) on import.
    (DeprecationWarning, r"JAXopt is no longer maintained"),
)
"""(category, message regex) of third-party warnings that say nothing about a tubedagger job."""

NOISY_STDOUT = re.compile(r"^Failed to import (mujoco_)?warp: ")
"""mujoco.mjx.warp prints this on stdout when the optional `warp` package is absent (MJX's GPU backend)."""

NOISY_MUJOCO = ("compiler attribute 'settotalmass' is deprecated",)
"""MuJoCo compiler warnings about Brax's own model files (halfcheetah's XML sets settotalmass)."""

_mujoco_quiet = False


def ignore_noise() -> None:
    """Add warning filters (in front) for `NOISY_WARNINGS`; every other warning keeps its own filter."""
    for category, message in NOISY_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)


def _mujoco_warning(message: str) -> None:
    if not any(noise in message for noise in NOISY_MUJOCO):
        print(f"MuJoCo warning: {message.strip()}", file=sys.stderr)


def quiet_third_party() -> None:
    """Silence the known-harmless messages of our dependencies, and only those.

    - `NOISY_WARNINGS` (filters matched on category and message);
    - the "Failed to import warp" lines: when mujoco.mjx is first imported
      (by Brax or our env code), its stdout is captured and every captured
      line but those is printed again;
    - MuJoCo's C-level warnings go through a handler that drops
      `NOISY_MUJOCO` and prints the rest to stderr (this also stops MuJoCo's
      default handler writing MUJOCO_LOG.TXT into the working folder); it is
      installed when mujoco is first imported.

    Neither module is imported here (`_AfterImport` hooks their first
    import): a command that never needs them (an ODE tube) does not pay for
    them (~0.15 s for mujoco, ~1 s for mujoco.mjx).
    """
    global _mujoco_quiet
    ignore_noise()
    if _mujoco_quiet:
        return
    _mujoco_quiet = True
    if "mujoco" in sys.modules:
        _quiet_mujoco(sys.modules["mujoco"])
    else:
        sys.meta_path.insert(0, _AfterImport("mujoco", _quiet_mujoco))
    if "mujoco.mjx" not in sys.modules:
        sys.meta_path.insert(0, _AfterImport("mujoco.mjx", stdout_filter=NOISY_STDOUT))


def _quiet_mujoco(mujoco) -> None:
    mujoco.set_mju_user_warning(_mujoco_warning)


class _AfterImport(importlib.abc.MetaPathFinder):
    """Finds module `name` once and wraps its import: its stdout lines matching `stdout_filter` are dropped
    (the others printed again), and `then(module)` runs once it has loaded."""

    def __init__(self, name: str, then: Callable | None = None, stdout_filter: re.Pattern | None = None):
        self.name, self.then, self.stdout_filter = name, then, stdout_filter

    def find_spec(self, fullname, path, target=None):
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)  # once; and the lookup below must not come back here
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        execute, then, stdout_filter = spec.loader.exec_module, self.then, self.stdout_filter

        def exec_module(module):
            captured = io.StringIO()
            try:
                with contextlib.redirect_stdout(captured) if stdout_filter else contextlib.nullcontext():
                    execute(module)
            finally:
                for line in captured.getvalue().splitlines():
                    if not stdout_filter.match(line):
                        print(line)
            if then is not None:
                then(module)

        spec.loader.exec_module = exec_module
        return spec
