"""Programs kept on disk, so that a rerun neither compiles nor traces them again.

Modules: `cache` (JAX's persistent compilation cache for the `tubedagger` command: its per-CPU folder,
the XLA level, the record of how long each program took to be ready), `export` (traced programs kept with
`jax.export`, compiled ODE tube programs with `kept_executable`, `program_key`/`code_digest`).

Import the modules themselves: this package imports nothing, so `programs.cache` loads before jax.
"""
