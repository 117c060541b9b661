"""Traced programs kept on disk (`jax.export`), so that a rerun neither traces nor (with the cache) compiles.

XLA's persistent compilation cache skips compiling a program, but not
tracing and lowering it, which is most of a loop program's time on a CPU
(a Brax env's step and reset are traced in Python; BENCHMARKS "Compile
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
"""

from __future__ import annotations

import functools
import hashlib
import pickle
from pathlib import Path
from typing import Any, Callable

import jax

SUFFIX = ".jaxprog"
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


def _read(path: Path):
    """(Exported, output treedef) from `path`, or None when it is missing or unreadable."""
    from jax import export

    try:
        data = pickle.loads(path.read_bytes())
        if data.get("format") != FORMAT:
            return None
        return export.deserialize(data["exported"]), data["out_tree"]
    except Exception:  # noqa: BLE001 - missing, cut short, from another jax: traced again and replaced
        return None
