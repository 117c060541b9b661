"""JAX's persistent compilation cache for the `tubedagger` command.

On a CPU, compiling is most of a short job's time (a Brax env takes 15-65 s,
a Van der Pol tube's three functions ~3 s), and the same programs come back
on every run of a command. The command line therefore keeps XLA's compiled
executables on disk (jax's own persistent cache) and reuses them when the
program, the jax version and the machine are the same.

Programs with host callbacks are never stored (XLA bakes the callback into
the executable), so before equinox (diffrax) is imported this also sets
EQX_ON_ERROR=nan (unless already set): solver failures then give NaN
outputs, which `compute_tube` turns into an error. The DAgger loop reports
its progress from the host between compiled calls (`loop.drive`), so its
programs carry no callback and are stored too: a rerun of a sweep or of the
demo reads them back (bench/bench_cache.py measures it).

One folder per CPU. JAX keys its entries by program, jax version and XLA
flags, but not by the host CPU's instruction set (the "platform version" of
the CPU backend is just "cpu"), and XLA:CPU's entries are native code for
the CPU that compiled them: a cache shared between machines (a home folder on
NFS) could hand an AVX-512 program to a CPU without AVX-512, which is what
XLA's loader warns about ("could lead to execution errors such as SIGILL").
Entries therefore go into a subfolder named by a hash of this CPU's model
and feature flags (`cpu_fingerprint`), so a program is only ever loaded on
the kind of CPU that compiled it.

Quiet. On a CPU with AVX-512, XLA records two LLVM *tuning* flags
(+prefer-no-gather, +prefer-no-scatter) among the compiled program's target
features, and its loader compares them with the host's *ISA* features, which
never include tuning flags; so every load from the cache logs 1-2 errors of
~1.8 KB each ending "could lead to execution errors such as SIGILL", even on
the machine that wrote the entry (jax-ml/jax#38445, openxla/xla#44565). The
program is loaded and runs correctly. With the per-CPU folder the check can
only ever fire falsely, so while the cache is on this sets
TF_CPP_MIN_LOG_LEVEL=3 (XLA's C++ log then shows only fatal messages; errors
still reach Python as exceptions) unless TF_CPP_MIN_LOG_LEVEL is already set
(to anything but the "1" that `import jax` sets by itself): set it yourself
(e.g. 0) to see XLA's C++ log.

Where: $TUBEDAGGER_COMPILATION_CACHE, else $XDG_CACHE_HOME/tubedagger/jax, else
~/.cache/tubedagger/jax; then cpu-<fingerprint>/ inside it.
`TUBEDAGGER_COMPILATION_CACHE=off` disables it. The library itself never
turns it on: call `enable_compilation_cache()` yourself (before or after
`import jax`: XLA reads the variable when jaxlib loads, and a loaded jaxlib
gets the level set directly).
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
from pathlib import Path

ENV_VAR = "TUBEDAGGER_COMPILATION_CACHE"
LOG_LEVEL_VAR = "TF_CPP_MIN_LOG_LEVEL"


def cpu_fingerprint(cpuinfo: str | None = None) -> str:
    """12 hex digits naming this CPU's kind: its architecture, model and instruction-set flags.

    Read from /proc/cpuinfo (the first processor's "model name" and "flags" on
    x86, "CPU implementer", "CPU part" and "Features" on ARM); elsewhere from
    `platform.processor()`. Two machines share a fingerprint only when
    compiled code of one runs on the other.
    """
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    wanted = ("model name", "flags", "cpu implementer", "cpu part", "features", "isa")
    seen: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key in wanted and key not in seen:
            seen[key] = " ".join(sorted(value.split())) if key in ("flags", "features", "isa") else value.strip()
    identity = [platform.machine()] + ([f"{k}={seen[k]}" for k in sorted(seen)] or [platform.processor()])
    return hashlib.sha256("\n".join(identity).encode()).hexdigest()[:12]


def _set_absl_level(level: int) -> None:
    """Set XLA's C++ log threshold in a process where jaxlib is loaded (jaxlib.utils, as jax's own
    logging_config does); nothing where this jaxlib lacks it."""
    try:
        from jaxlib import utils

        utils.absl_set_min_log_level(level)
    except (ImportError, AttributeError):
        pass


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
    """Keep compiled XLA programs in `path` (default: `cache_dir()`)/cpu-<fingerprint>; return that folder, or None.

    Only programs that took at least `min_compile_seconds` to compile are
    stored, so the folder holds the expensive ones (envs, loops, tubes), not
    every small eager operation. A folder that cannot be created turns the
    cache off with a one-line warning on stderr (None is returned).
    """
    if "equinox" not in sys.modules:
        # XLA does not store programs with host callbacks, nor does jax.export serialize them
        # (`tubedagger.programs.export`, cache on or off), and equinox's runtime checks (inside every diffrax
        # solve) are host callbacks unless they are told to return NaN instead; tube construction
        # reports NaN rollouts as an error naming the system. Equinox reads this once, when it is imported.
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    folder = Path(path).expanduser() if path is not None else cache_dir()
    if folder is None:
        return None
    # The loader's feature check is redundant in a per-CPU folder and always fires on AVX-512 hosts
    # (see the module docstring). XLA reads the level once, when jaxlib's extension loads (import jax);
    # if that has happened already, absl's level is set directly.
    # `import jax` itself sets the variable to "1" when it is unset: a "1" in a process where jaxlib is
    # loaded is taken for jax's default, not the user's choice.
    loaded = "jaxlib._jax" in sys.modules
    given = os.environ.get(LOG_LEVEL_VAR)
    if given is None or (loaded and given == "1"):
        os.environ[LOG_LEVEL_VAR] = "3"
        if loaded:
            _set_absl_level(3)
    folder = folder / f"cpu-{cpu_fingerprint()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # a read-only home must not stop a command: it only runs slower
        print(f"tubedagger: warning: compilation cache off, cannot create {folder}: {error.strerror or error}",
              file=sys.stderr)
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


FAST_COMPILE_OPTION = "--xla_backend_optimization_level"
FAST_COMPILE_LEVEL = 1
"""LLVM's optimization level for XLA:CPU's generated code in the `tubedagger` command and the test suite.

XLA's default is 2. At 1 the demo's programs run as fast and compile faster on some CPUs (in about two thirds
of the time on an Intel Xeon, "Compile once, run at once"; about as fast on an AMD EPYC, "A fast daily loop";
`python bench/bench_xla_level.py` measures both levels side by side); their floats may differ from level 2's in
the last bits, which long episodes can amplify into other trajectories, so the command's numbers are those of
level 1. Level 0 compiles little faster and runs the loop several times slower."""


def use_fast_compile() -> bool:
    """Compile at LLVM level `FAST_COMPILE_LEVEL` (XLA_FLAGS) unless the user's XLA_FLAGS names a level.

    XLA reads XLA_FLAGS once, when jaxlib's extension loads (`import jax`): call this before that. Returns
    whether this process compiles at that level: False where jaxlib was loaded already or the user chose a
    level other than it. Subprocesses inherit the variable.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if FAST_COMPILE_OPTION in flags:
        return f"{FAST_COMPILE_OPTION}={FAST_COMPILE_LEVEL}" in flags.split()
    if "jaxlib._jax" in sys.modules:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FAST_COMPILE_OPTION}={FAST_COMPILE_LEVEL}".strip()
    return True


PROGRAM_SECONDS_FILE = "program-seconds.json"
"""{program key: {"first": s, "again": s}} in the cache folder: how long a sweep group's programs took to be
ready on this machine the first time (compiled) and the last time after that (read back from this cache),
for the estimate on the progress line."""


def _seconds_file() -> Path | None:
    import jax

    folder = jax.config.jax_compilation_cache_dir
    return Path(folder) / PROGRAM_SECONDS_FILE if folder else None


def _read_seconds(path: Path) -> dict:
    import json

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):  # missing, or torn by a concurrent writer: an estimate is only a hint
        return {}
    return data if isinstance(data, dict) else {}


def _readings(value) -> dict[str, float]:
    if isinstance(value, (int, float)):  # the record of earlier versions: one reading, taken as the first
        return {"first": float(value)}
    if not isinstance(value, dict):
        return {}
    return {k: float(v) for k, v in value.items() if k in ("first", "again") and isinstance(v, (int, float))}


def program_seconds(key: str) -> dict[str, float]:
    """The seconds recorded for program `key` on this machine: {"first": compiled, "again": read back from
    the cache}, either absent ({} when none is recorded or the cache is off)."""
    path = _seconds_file()
    return _readings(_read_seconds(path).get(key)) if path is not None else {}


def expected_seconds(key: str) -> float | None:
    """How long program `key` should take to be ready now, or None when nothing recorded says.

    The record lives in the cache folder, so a record means the cache held the program's compiled form the
    last time: this time it is read back, and "again" is the estimate. With only a "first" reading, the
    first-to-again ratio of the other programs recorded here scales it. Without a record the program
    compiles afresh, which no record of this machine predicts (None).
    """
    path = _seconds_file()
    data = _read_seconds(path) if path is not None else {}
    mine = _readings(data.get(key))
    if "again" in mine:
        return mine["again"]
    if "first" not in mine:
        return None
    both = [r for r in map(_readings, data.values()) if {"first", "again"} <= set(r) and r["first"] > 0]
    if not both:
        return None
    ratios = sorted(r["again"] / r["first"] for r in both)
    return mine["first"] * ratios[len(ratios) // 2]


def record_program_seconds(key: str, seconds: float) -> None:
    """Record `seconds` for program `key`: its "first" reading when none is recorded, else its "again" (written
    to a temporary file, then renamed; nothing when the cache is off)."""
    import json

    from tubedagger.io_utils import atomic_output

    path = _seconds_file()
    if path is None or not path.parent.is_dir():
        return
    data = _read_seconds(path)
    readings = _readings(data.get(key))
    readings["again" if readings else "first"] = round(float(seconds), 3)
    data[key] = readings
    try:
        with atomic_output(path) as tmp:
            Path(tmp).write_text(json.dumps(data, sort_keys=True))
    except OSError:  # a full or read-only disk must not stop a sweep over a hint
        pass


def program_store() -> Path | None:
    """The folder of kept programs (`tubedagger.programs.export`: traced loop programs, compiled ODE tube programs)
    beside the compiled ones (per CPU, as the cache is), or None when the persistent cache is off: a
    program is kept only where its compiled form could be kept too."""
    import jax

    folder = jax.config.jax_compilation_cache_dir
    return Path(folder) / "programs" if folder else None
