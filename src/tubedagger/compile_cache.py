"""JAX's persistent compilation cache for the `tubedagger` command.

On a CPU, compiling is most of a short job's time (a Brax env takes 15-65 s,
a Van der Pol tube's three functions ~3 s), and the same programs come back
on every run of a command. The command line therefore keeps XLA's compiled
executables on disk (jax's own persistent cache) and reuses them when the
program, the jax version and the machine are the same.

Programs with host callbacks are never stored, so before equinox (diffrax)
is imported this also sets EQX_ON_ERROR=nan (unless already set): solver
failures then give NaN outputs, which `compute_tube` turns into an error.

Where: $TUBEDAGGER_COMPILATION_CACHE, else $XDG_CACHE_HOME/tubedagger/jax, else
~/.cache/tubedagger/jax. `TUBEDAGGER_COMPILATION_CACHE=off` disables it. The
library itself never turns it on: call `enable_compilation_cache()` yourself.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV_VAR = "TUBEDAGGER_COMPILATION_CACHE"


def cache_dir() -> Path | None:
    """The cache folder the environment asks for, or None when it is switched off."""
    value = os.environ.get(ENV_VAR, "")
    if value.lower() in ("off", "0", "false", "none"):
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "tubedagger" / "jax"


def enable_compilation_cache(path: str | Path | None = None, *, min_compile_seconds: float = 0.5) -> Path | None:
    """Keep compiled XLA programs in `path` (default: `cache_dir()`); return the folder used, or None.

    Only programs that took at least `min_compile_seconds` to compile are
    stored, so the folder holds the expensive ones (envs, loops, tubes), not
    every small eager operation.
    """
    import jax

    folder = Path(path).expanduser() if path is not None else cache_dir()
    if folder is None:
        return None
    if "equinox" not in sys.modules:
        # XLA does not store programs with host callbacks, and equinox's runtime
        # checks (inside every diffrax solve) are host callbacks unless they are
        # told to return NaN instead; tube construction reports NaN rollouts as an
        # error naming the system. Equinox reads this once, when it is imported.
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
