"""Programs kept on disk, so that a rerun neither traces nor compiles: traced ones (`jax.export`) and
compiled ones (`kept_executable`).

XLA's persistent compilation cache skips compiling a program, but not
tracing and lowering it, which is most of a loop program's time on a CPU
(a Brax env's step and reset are traced in Python; BENCHMARKS-HISTORY.md "Compile
once"). `exported_program(fn, args, folder, key)` therefore stores the
lowered program once, as jax's serialized `Exported` (StableHLO) plus the
pickled structure of its output, under `folder/<key>-<digest>.jaxprog`, and
a later call with the same key and argument shapes reads it back and
compiles it (a hit in the persistent cache when that is on). The program
is always compiled from its exported form, stored or fresh, so a cold and
a warm run compile the same module and compute the same numbers.

The caller's key must name everything the traced function closes over
(env, expert, gate, tube, configuration); `program_key` adds what the
code is: a digest of this package's source files and the versions of jax,
jaxlib, brax and flax. A file that cannot be read back (cut short, another
jax) is traced again and replaced.

`kept_executable(fn, args, folder, key)` keeps the compiled executable
itself (`jax.experimental.serialize_executable`), for programs whose
lowering costs more than their compile (an ODE tube's diffrax solve:
~0.6 s to lower the exported module again, ~0.05 s to load the
executable). The executable is this CPU's and this jaxlib's, so its folder
must be per machine (`programs.cache.program_store()` is). A cold and a warm
run call the very same executable, so they compute the same numbers.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import hashlib
import math
import pickle
import threading
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

SUFFIX = ".jaxprog"
EXECUTABLE_SUFFIX = ".jaxexe"
FORMAT = 1


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """16 hex digits over this package's source files and the versions of the libraries it traces through."""
    import importlib.metadata as metadata

    import tubedagger

    digest = hashlib.sha256(f"format {FORMAT}".encode())
    for name in ("jax", "jaxlib", "brax", "flax"):
        try:
            digest.update(f"{name} {metadata.version(name)}\n".encode())
        except metadata.PackageNotFoundError:
            digest.update(f"{name} missing\n".encode())
    root = Path(tubedagger.__file__).parent
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def program_key(name: str, what: dict) -> str:
    """'<name>-<digest>': a file name for the program `what` describes, under this code."""
    import json

    text = json.dumps({"what": what, "code": code_digest()}, sort_keys=True, default=str)
    return f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:24]}"


def _signature(leaves) -> str:
    return hashlib.sha256(repr([(tuple(x.shape), str(x.dtype)) for x in leaves]).encode()).hexdigest()[:12]


def exported_program(fn: Callable, args: tuple, folder: Path | None, key: str) -> tuple[Callable, Any]:
    """(compiled callable taking and returning the pytrees of `fn`, its output's ShapeDtypeStructs).

    `args` are arrays or ShapeDtypeStructs. With `folder` None nothing is
    stored: `fn` is traced, exported and compiled from that export.
    """
    from jax import export

    from tubedagger.io_utils import atomic_output

    leaves, in_tree = jax.tree_util.tree_flatten(args)
    abstract = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
    path = None if folder is None else Path(folder) / f"{key}-{_signature(abstract)}{SUFFIX}"
    loaded = _read(path) if path is not None else None
    if loaded is None:
        out_tree: list = []

        def flat(*flat_leaves):
            out = fn(*jax.tree_util.tree_unflatten(in_tree, list(flat_leaves)))
            out_leaves, tree = jax.tree_util.tree_flatten(out)
            out_tree.append(tree)
            return out_leaves

        exported = export.export(jax.jit(flat))(*abstract)
        loaded = exported, out_tree[0]
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                with atomic_output(path) as tmp:
                    Path(tmp).write_bytes(pickle.dumps({"format": FORMAT, "exported": exported.serialize(),
                                                        "out_tree": out_tree[0]}))
            except OSError:  # a full or read-only disk: this run is only slower next time
                pass
    exported, tree = loaded
    compiled = jax.jit(exported.call).lower(*abstract).compile()

    def call(*call_args):
        return jax.tree_util.tree_unflatten(tree, compiled(*jax.tree_util.tree_leaves(call_args)))

    out_info = jax.tree_util.tree_unflatten(tree, list(exported.out_avals))
    out_info = jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), out_info)
    return call, out_info


def kept_executable(fn: Callable, args: tuple, folder: Path | None, key: str, *,
                    compiler_options: dict | None = None):
    """`jax.jit(fn)` compiled for `args` (arrays or ShapeDtypeStructs, any pytree) with XLA's
    `compiler_options`: a `jax.stages.Compiled`, called with the pytrees of `fn`.

    With `folder`, the executable is read from `folder/<key>-<signature>.jaxexe` when it is there (no
    trace, no lowering, no compile), and written there when it is not. `key` must name everything `fn`
    closes over and the compiler options (`program_key`). A program that cannot be serialized (host
    callbacks) is compiled and not kept; a file that cannot be read back is replaced.
    """
    from jax.experimental import serialize_executable

    from tubedagger.io_utils import atomic_output

    abstract = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), args)
    path = None if folder is None else Path(folder) / (
        f"{key}-{_signature(jax.tree_util.tree_leaves(abstract))}{EXECUTABLE_SUFFIX}")
    if path is not None and path.exists():
        try:
            data = pickle.loads(path.read_bytes())
            if data.get("format") == FORMAT:
                _initialize_lapack()
                return serialize_executable.deserialize_and_load(data["payload"], data["in_tree"],
                                                                 data["out_tree"])
        except Exception:  # noqa: BLE001 - cut short, from another jaxlib: compiled again and replaced
            pass
    lowered = jax.jit(fn).lower(*abstract)
    if path is None:
        return lowered.compile(compiler_options)
    # An executable loaded from XLA's persistent cache serializes without its code (calling it after a
    # round trip fails with "Function ... not found"), so a kept program is compiled afresh: it does not
    # go to the persistent cache (it is kept here instead), and one that came from there is not kept.
    hits = _cache_hits[threading.get_ident()]
    with _not_written_to_persistent_cache():
        compiled = lowered.compile(compiler_options)
    if _cache_hits[threading.get_ident()] == hits:
        try:
            payload, in_tree, out_tree = serialize_executable.serialize(compiled)
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_output(path) as tmp:
                Path(tmp).write_bytes(pickle.dumps({"format": FORMAT, "payload": payload, "in_tree": in_tree,
                                                    "out_tree": out_tree}))
        except OSError:  # a full or read-only disk: this run is only slower next time
            pass
        except Exception:  # noqa: BLE001 - not serializable (host callbacks): compiled, not kept
            pass
    return compiled


_cache_hits: collections.Counter = collections.Counter()
"""Persistent-cache hits per thread (jax records the event in the compiling thread)."""


def _count_hit(event: str, **_) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _cache_hits[threading.get_ident()] += 1


jax.monitoring.register_event_listener(_count_hit)


def _not_written_to_persistent_cache():
    """A context (this thread only) whose compiles XLA's persistent cache does not store."""
    try:
        from jax._src import config  # no public switch per compile; the state is thread-local
    except ImportError:
        return contextlib.nullcontext()
    return config.persistent_cache_min_compile_time_secs(math.inf)


def _read(path: Path):
    """(Exported, output treedef) from `path`, or None when it is missing or unreadable."""
    from jax import export

    try:
        data = pickle.loads(path.read_bytes())
        if data.get("format") != FORMAT:
            return None
        exported = export.deserialize(data["exported"])
    except Exception:  # noqa: BLE001 - missing, cut short, from another jax: traced again and replaced
        return None
    _initialize_lapack()
    return exported, data["out_tree"]


@functools.lru_cache(maxsize=1)
def _initialize_lapack() -> None:
    """Fill jaxlib's table of CPU LAPACK kernels (eigh, cholesky, ...), as lowering any of them does.

    A program read back from disk is never lowered in this process, and calling its LAPACK custom calls
    before the table is filled jumps through a null pointer (a segfault; jax issue #29610). jaxlib's own
    `prepare_lapack_call` (what every LAPACK lowering rule calls) fills the whole table; where a jaxlib
    lacks it, lowering one small Cholesky does the same (~0.2 s).
    """
    try:
        from jaxlib import lapack

        lapack.prepare_lapack_call("potrf_ffi", np.float32)
    except (ImportError, AttributeError):
        import jax.numpy as jnp

        jax.jit(jnp.linalg.cholesky).lower(jax.ShapeDtypeStruct((1, 1), jnp.float32))
