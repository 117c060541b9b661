"""A batch of runs driven from the host: compiled once, called iteration by iteration.

    program = make_program(env, expert, gate=gate, config=config)
    batch = compile_batch(program, keys, params)       # keys (C, 2), params with (C,) leaves
    metrics = batch.run(keys, params, progress_fn=lambda i, out: ...)

The same numbers as `jax.jit(jax.vmap(make_run(...)))(keys, params)`
(tests/loop/test_drive.py), computed by four compiled programs of the
vmapped `Program` pieces instead of one: demonstrate (the expert episodes
that seed the dataset), start (the dataset, the first novice and gate),
one iteration (called `iterations` times from Python), finish (the run/*
totals). Why:

- progress: `progress_fn` runs on the host between two calls, so no program
  carries a host callback, and XLA's persistent compilation cache can keep
  every one of them (`tubedagger.programs.cache`): a second process compiles
  nothing;
- a smaller program: the iteration is compiled once, not inside a scan with
  the seeding rollouts around it;
- early stop: once the stop rule has ended every run of the batch, the
  remaining iterations are not computed; their outputs repeat the last one
  with iteration/active 0, which is what the masked scan computes;
- shared demonstrations: they involve no gate, so batches of several gates
  over the same seeds can take them from one `demonstrate_batch` instead of
  each compiling and running the expert's episodes (a sweep does).

`compile_batch` lowers and compiles ahead of running (`on_compile` hears
each program's name and seconds), so a caller can compile several batches
before running any, or show the compilation while it happens.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.loop.params import RunParams
from tubedagger.loop.run import Program

ProgressFn = Callable[[int, dict], None]
"""progress_fn(iteration, {name: (C,) numpy array}) on the host after each iteration of a batch of C runs,
skipped (masked) iterations included."""

CompileFn = Callable[[str, float], None]
"""on_compile(program name, seconds to lower and compile it) after each of a batch's three programs."""


@dataclasses.dataclass(frozen=True)
class CompiledBatch:
    """The compiled pieces of one `Program` over a batch of C runs (see the module docstring)."""

    program: Program
    demonstrate: Any
    """The compiled demonstrations of the batch, or None when they were given (`demonstrations`)."""
    demonstrations: Any
    start: Any
    iterate: Any
    finish: Any
    seconds: dict
    """{program name: seconds to lower and compile it}: "demonstrate" (unless given), "start", "iterate",
    "finish"."""

    def run(self, keys: jax.Array, params: RunParams, progress_fn: ProgressFn | None = None) -> dict:
        """{name: array with a leading (C,) axis}: the metrics of `jax.vmap(make_run(...))(keys, params)`."""
        demonstrations = self.demonstrations if self.demonstrate is None else self.demonstrate(keys)
        carry, iteration_keys = self.start(keys, params, demonstrations)
        iteration_keys = np.asarray(iteration_keys)  # (C, iterations, 2): sliced on the host, no op per slice
        outs: list[dict] = []
        stopped = np.zeros(iteration_keys.shape[0], bool)
        for i in range(self.program.iterations):
            if stopped.all():
                # Every run is masked from here on: the scan would repeat the last outputs, inactive.
                out = {**outs[-1], "iteration/active": np.zeros_like(stopped)}
            else:
                carry, metrics, active, stopped = self.iterate(carry, params, np.int32(i), iteration_keys[:, i])
                metrics, active, stopped = jax.device_get((metrics, active, stopped))
                # An inactive run repeats its last output (iteration 0 is always active: patience >= 1).
                out = {name: value if not outs else np.where(_along(active, value), value, outs[-1][name])
                       for name, value in metrics.items()}
                out["iteration/active"] = active
            outs.append(out)
            if progress_fn is not None:
                progress_fn(i, out)
        per_iteration = {name: np.stack([out[name] for out in outs], axis=1) for name in outs[0]}
        return jax.device_get(self.finish(carry, per_iteration))


def _along(flags: np.ndarray, value: np.ndarray) -> np.ndarray:
    """(C,) flags shaped to broadcast against a (C, ...) value."""
    return flags.reshape(flags.shape + (1,) * (np.ndim(value) - 1))


OWN = "own"
"""`compile_batch(demonstrations=OWN)`: the batch compiles and runs its own demonstrations."""


def _compiler(store: Path | None, key: str | None, seconds: dict, on_compile: CompileFn | None):
    """compiled(name, fn, *args) -> (executable, out_info): through the kept programs when `store` and `key`."""
    from tubedagger.programs.export import exported_program

    def compiled(name: str, fn, *args):
        begin = time.perf_counter()
        if store is not None and key is not None:
            result, out_info = exported_program(fn, args, store, f"{key}-{name}")
        else:
            lowered = jax.jit(fn).lower(*args)
            result, out_info = lowered.compile(), lowered.out_info
        seconds[name] = time.perf_counter() - begin
        if on_compile is not None:
            on_compile(name, seconds[name])
        return result, out_info

    return compiled


def demonstrate_batch(program: Program, keys: jax.Array, *, on_compile: CompileFn | None = None,
                      store: Path | None = None, key: str | None = None):
    """`program.demonstrate` vmapped over `keys` (C, 2), compiled and run: leaves with a leading (C,) axis (or
    None: nothing seeds the dataset). Any program with the same env, expert and `demonstrations_id` gives the
    same; `store` and `key` (naming all of that) keep the traced program as `compile_batch` does."""
    compiled = _compiler(store, key, {}, on_compile)
    demonstrate, _ = compiled("demonstrate", jax.vmap(program.demonstrate), keys)
    return demonstrate(keys)


def compile_batch(program: Program, keys: jax.Array, params: RunParams, *,
                  on_compile: CompileFn | None = None, store: Path | None = None,
                  key: str | None = None, demonstrations=OWN) -> CompiledBatch:
    """Lower and compile `program`'s pieces for `keys` (C, 2) and `params` (leaves with a leading (C,) axis).

    `demonstrations`: OWN (the default) compiles `program.demonstrate` into
    the batch; else the `demonstrate_batch` of these keys (from a program
    with the same `demonstrations_id`), which the batch then uses as given.

    Each program goes through JAX's persistent compilation cache when it is
    on (`tubedagger.programs.cache.enable_compilation_cache`). With a `store`
    folder and a `key` that names everything the program closes over (the
    sweep's cell ids do), each piece is also kept there traced
    (`tubedagger.programs.export`): a later call with the same key traces nothing.
    """
    seconds: dict[str, float] = {}
    compiled = _compiler(store, key, seconds, on_compile)
    demonstrate = None
    if isinstance(demonstrations, str) and demonstrations == OWN:
        demonstrate, demonstrations = compiled("demonstrate", jax.vmap(program.demonstrate), keys)
    start, (carry, iteration_keys) = compiled("start", jax.vmap(program.start), keys, params, demonstrations)
    index = jax.ShapeDtypeStruct((), jnp.int32)
    # Not `key`: that names this group's programs in the store, and each of the three must be stored under it.
    iteration_key = jax.ShapeDtypeStruct(iteration_keys.shape[:1] + iteration_keys.shape[2:], iteration_keys.dtype)
    iterate, (_, metrics, active, _) = compiled("iterate", jax.vmap(program.iterate, in_axes=(0, 0, None, 0)),
                                                carry, params, index, iteration_key)
    out = {**metrics, "iteration/active": active}
    per_iteration = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape[:1] + (program.iterations,) + x.shape[1:], x.dtype), out)
    finish, _ = compiled("finish", jax.vmap(program.finish), carry, per_iteration)
    return CompiledBatch(program=program, demonstrate=demonstrate, demonstrations=None if demonstrate is not None else demonstrations,
                         start=start, iterate=iterate, finish=finish, seconds=seconds)


def run_batch(program: Program, keys: jax.Array, params: RunParams, progress_fn: ProgressFn | None = None) -> dict:
    """Compile `program` for this batch and run it (`compile_batch(...).run(...)`)."""
    return compile_batch(program, keys, params).run(keys, params, progress_fn)
