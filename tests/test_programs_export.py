"""Programs kept on disk (`tubedagger.programs.export`): the same numbers, no second trace, a bad file replaced."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tubedagger.programs.export import EXECUTABLE_SUFFIX, SUFFIX, exported_program, kept_executable, program_key


@struct.dataclass
class Pair:
    a: jax.Array
    b: jax.Array


def test_a_stored_program_is_read_back_untraced_and_computes_the_same(tmp_path):
    traces = []

    def pure(x, pair):
        return {"sum": jnp.sin(x) + pair.a, "pair": Pair(a=pair.b * 2.0, b=jnp.cumsum(x))}

    def fn(x, pair):
        traces.append(1)
        return pure(x, pair)

    args = (jnp.arange(4.0), Pair(a=jnp.ones(4), b=jnp.float32(3.0)))
    key = program_key("t", {"what": "a test"})
    first, info = exported_program(fn, args, tmp_path, key)
    second, info_again = exported_program(fn, args, tmp_path, key)
    assert len(traces) == 1 and len(list(tmp_path.glob(f"*{SUFFIX}"))) == 1
    direct = jax.jit(pure)(*args)
    for out in (first(*args), second(*args)):
        assert jax.tree_util.tree_structure(out) == jax.tree_util.tree_structure(direct)
        for got, want in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(direct)):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert info == info_again and info["pair"].b.shape == (4,)
    # Other shapes are another program; a file cut short is traced again and replaced.
    exported_program(fn, (jnp.arange(5.0), Pair(a=jnp.ones(5), b=jnp.float32(3.0))), tmp_path, key)
    assert len(traces) == 2 and len(list(tmp_path.glob(f"*{SUFFIX}"))) == 2
    path = sorted(tmp_path.glob(f"*{SUFFIX}"), key=lambda p: p.stat().st_mtime)[0]
    path.write_bytes(path.read_bytes()[:50])
    again, _ = exported_program(fn, args, tmp_path, key)
    assert len(traces) == 3
    np.testing.assert_array_equal(np.asarray(again(*args)["sum"]), np.asarray(direct["sum"]))


def test_program_keys_change_with_what_they_name():
    assert program_key("g", {"cells": ["a"]}) == program_key("g", {"cells": ["a"]})
    assert program_key("g", {"cells": ["a"]}) != program_key("g", {"cells": ["b"]})


def test_a_kept_executable_is_loaded_untraced_and_computes_the_same(tmp_path):
    traces = []

    def fn(x, pair):
        traces.append(1)
        return {"eig": jnp.linalg.eigvalsh(jnp.outer(x, x) + jnp.eye(4)), "pair": Pair(a=pair.b * 2.0, b=x.cumsum())}

    args = (jnp.arange(4.0), Pair(a=jnp.ones(4), b=jnp.float32(3.0)))
    def kept(folder):  # a new function each time: jax's own trace cache would hide a second trace
        return kept_executable(lambda *a: fn(*a), args, folder, key)

    key = program_key("k", {"what": "a test"})
    first, second = kept(tmp_path), kept(tmp_path)
    assert len(traces) == 1 and len(list(tmp_path.glob(f"*{EXECUTABLE_SUFFIX}"))) == 1
    want = first(*args)
    for got in (second(*args), jax.jit(fn)(*args)):
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Without a folder nothing is kept; a file cut short is compiled again and replaced.
    kept(None)
    assert len(traces) == 3 and len(list(tmp_path.glob(f"*{EXECUTABLE_SUFFIX}"))) == 1
    path = next(tmp_path.glob(f"*{EXECUTABLE_SUFFIX}"))
    path.write_bytes(path.read_bytes()[:100])
    again = kept(tmp_path)
    assert len(traces) == 4 and path.stat().st_size > 100
    np.testing.assert_array_equal(np.asarray(again(*args)["eig"]), np.asarray(want["eig"]))


PERSISTENT_HIT = (
    "import sys\n"
    "from tubedagger.programs.cache import enable_compilation_cache\n"
    "enable_compilation_cache(sys.argv[1], min_compile_seconds=0.0)\n"
    "import jax, jax.numpy as jnp\n"
    "from pathlib import Path\n"
    "from tubedagger.programs.export import EXECUTABLE_SUFFIX, kept_executable\n"
    "fn = lambda x: jnp.sin(x).cumsum()\n"
    "x = jnp.arange(8.0)\n"
    "if sys.argv[3] == 'plain':  # into the persistent cache: a later process's kept compile hits it\n"
    "    jax.jit(fn).lower(jax.ShapeDtypeStruct(x.shape, x.dtype)).compile()\n"
    "    raise SystemExit\n"
    "out = kept_executable(fn, (x,), Path(sys.argv[2]), 'k')(x)\n"
    "print('kept', len(list(Path(sys.argv[2]).glob('*' + EXECUTABLE_SUFFIX))), float(out[-1]))\n"
)


def _hit_script(cache, kept, order):
    return subprocess.run([sys.executable, "-c", PERSISTENT_HIT, str(cache), str(kept), order],
                          capture_output=True, text=True, timeout=300)


def test_an_executable_from_the_persistent_cache_is_not_kept(tmp_path):
    """An executable XLA's persistent cache loaded serializes without its code (a later process that loads
    it fails with "Function ... not found"), so it is not kept; one compiled afresh is, goes to no
    persistent cache, and a later process loads it and computes the same."""
    plain = _hit_script(tmp_path / "cache-a", tmp_path / "kept-a", "plain")
    hit = _hit_script(tmp_path / "cache-a", tmp_path / "kept-a", "kept")
    fresh = _hit_script(tmp_path / "cache-b", tmp_path / "kept-b", "kept")
    for run in (plain, hit, fresh):
        assert run.returncode == 0, run.stderr[-2000:]
    assert hit.stdout.split()[1] == "0" and fresh.stdout.split()[1] == "1"
    assert not list((tmp_path / "cache-b").rglob("jit__lambda*"))  # kept, not in the persistent cache
    loaded = _hit_script(tmp_path / "cache-b", tmp_path / "kept-b", "kept")
    assert loaded.returncode == 0 and loaded.stdout.split()[1:] == fresh.stdout.split()[1:], loaded.stderr[-2000:]
