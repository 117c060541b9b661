"""Traced programs kept on disk (`loop.exported`): the same numbers, no second trace, a bad file replaced."""

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tubedagger.loop.exported import SUFFIX, exported_program, program_key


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
