"""Interactive imitation (paper, Algorithm 1): one compiled loop, every algorithm a gate.

    from tubedagger.loop import LoopConfig, RunParams, TubeGate, make_run
    gate = TubeGate(tube=tube)
    run = make_run(env, expert, gate=gate, config=LoopConfig(iterations=10))
    metrics = jax.jit(run)(key, RunParams(gate=gate.params(beta_minus=0.2, beta_plus=0.7)))

Modules: `config` (LoopConfig), `params` (traced parameters: LoopParams,
RunParams, `stack`), `gates` (each gate with its own Params), `algorithms`
(the registry: one entry per algorithm), `step` (one step of Algorithm 1,
shared by the compiled loop and host-side drivers), `hysteresis` (the mode
logic), `buffer` (the dataset), `novice` (MLP / ensemble, MSE + Adam),
`doubt` (the doubt classifier), `metrics`, `run` (the run as one pure function, and its
pieces), `drive` (the pieces compiled and called from the host, with progress).

The names below are imported on first use (PEP 562), so that `tubedagger.loop.config` (LoopConfig,
no jax) can be read by the command line's help without importing jax.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    **dict.fromkeys(("ALGORITHMS", "Algorithm", "get_algorithm", "register", "unregister"), "algorithms"),
    **dict.fromkeys(("Buffer", "ROW_INFO", "buffer_add", "buffer_init", "buffer_rows", "sample_indices"), "buffer"),
    **dict.fromkeys(("LoopConfig",), "config"),
    **dict.fromkeys(("DoubtClassifier", "DoubtState"), "doubt"),
    **dict.fromkeys(("CompiledBatch", "ProgressFn", "compile_batch", "demonstrate_batch", "run_batch"), "drive"),
    **dict.fromkeys((
        "BCGate", "DAGGER_SCHEDULES", "DAggerGate", "DAggerParams", "DistanceGate", "DistanceParams",
        "ENSEMBLE_DOUBTS", "EnsembleGate", "EnsembleHysteresisGate", "EnsembleHysteresisParams",
        "EnsembleParams", "Gate", "GateScore", "HysteresisParams", "LazyDistanceGate", "LazyDistanceParams",
        "LazyGate", "LazyParams", "LoopSpec", "NoState", "SafeGate", "SafeParams", "StepContext", "TubeGate",
        "TubeParams", "discrepancy", "member_spread"), "gates"),
    **dict.fromkeys(("HGGate", "HGParams", "ensemble_doubt"), "hg"),
    **dict.fromkeys(("ModeOutput", "ModeState", "mode_init", "mode_step"), "hysteresis"),
    **dict.fromkeys(("NOT_SOLVED", "iteration_metrics", "run_totals", "until_solved_nan"), "metrics"),
    **dict.fromkeys(("MLP", "Novice", "NoviceState"), "novice"),
    **dict.fromkeys(("EmptyParams", "LoopParams", "Params", "RunParams", "stack"), "params"),
    **dict.fromkeys(("Program", "make_program", "make_run", "vmap_grid"), "run"),
    **dict.fromkeys(("Decision", "EpisodeState", "StepRecord", "decide", "episode_start", "executed_action"), "step"),
    **dict.fromkeys(("ThriftyGate", "ThriftyParams"), "thrifty"),
}
"""Exported name -> the module of tubedagger.loop that defines it."""
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'tubedagger.loop' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"tubedagger.loop.{_EXPORTS[name]}"), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
