"""Rewrite golden/nav2d_metrics.npz from the current code: `python tests/loop/golden/regenerate.py [GATE ...]`.

With gate names (keys of `loop_helpers.GOLDEN_SETUPS`) only those gates' arrays are rewritten (a new gate's
are added) and every other gate's recorded arrays are kept as they are.

Only for a change whose effect on the golden numbers is understood and
explained in its commit: the golden test exists to catch the others. Every
metric of every gate in `loop_helpers.GOLDEN_SETUPS` is written; the old
file is replaced only once the new one is complete.
"""

import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # loop_helpers

from tubedagger.programs.cache import use_fast_compile  # noqa: E402

# The suite's XLA level (tests/conftest.py), before jax loads: the file holds the numbers the tests compute.
assert use_fast_compile(), "the goldens are recorded at the suite's LLVM level; XLA_FLAGS asks for another"

import numpy as np  # noqa: E402
from loop_helpers import GOLDEN_SETUPS, golden_metrics, golden_tube  # noqa: E402

from tubedagger.envs import make_env  # noqa: E402
from tubedagger.experts import load_shipped_expert  # noqa: E402


def main(names: list[str]) -> None:
    unknown = sorted(set(names) - set(GOLDEN_SETUPS))
    if unknown:
        raise SystemExit(f"unknown golden gate {unknown[0]!r}; allowed: {', '.join(GOLDEN_SETUPS)}")
    target = HERE / "nav2d_metrics.npz"
    arrays = {}
    if names and target.is_file():
        with np.load(target) as old:
            arrays = {key: old[key] for key in old.files if key.split("|", 1)[0] not in names}
    env, expert = make_env("nav2d"), load_shipped_expert("nav2d")
    tube = golden_tube(env, expert)
    for name in names or GOLDEN_SETUPS:
        print(f"golden run: {name}", flush=True)
        arrays.update({f"{name}|{key}": np.asarray(value) for key, value in golden_metrics(name, env, expert,
                                                                                           tube).items()})
    handle, tmp = tempfile.mkstemp(dir=HERE, prefix=".nav2d_metrics.", suffix=".npz")
    with os.fdopen(handle, "wb") as file:
        np.savez(file, **arrays)
    os.replace(tmp, target)
    print(f"wrote {len(arrays)} arrays to {target}")


if __name__ == "__main__":
    main(sys.argv[1:])
