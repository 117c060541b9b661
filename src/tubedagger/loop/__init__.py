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
"""

from tubedagger.loop.algorithms import ALGORITHMS, Algorithm, get_algorithm, register, unregister
from tubedagger.loop.buffer import Buffer, buffer_add, buffer_init, sample_indices
from tubedagger.loop.config import LoopConfig
from tubedagger.loop.doubt import DoubtClassifier, DoubtState
from tubedagger.loop.gates import (
    DAGGER_SCHEDULES,
    ENSEMBLE_DOUBTS,
    BCGate,
    DAggerGate,
    DAggerParams,
    DistanceGate,
    DistanceParams,
    EnsembleGate,
    EnsembleHysteresisGate,
    EnsembleHysteresisParams,
    EnsembleParams,
    Gate,
    GateScore,
    HysteresisParams,
    LazyDistanceGate,
    LazyDistanceParams,
    LazyGate,
    LazyParams,
    LoopSpec,
    NoState,
    SafeGate,
    SafeParams,
    StepContext,
    TubeGate,
    TubeParams,
    discrepancy,
    member_spread,
)
from tubedagger.loop.hg import HGGate, HGParams, ensemble_doubt
from tubedagger.loop.thrifty import ThriftyGate, ThriftyParams
from tubedagger.loop.hysteresis import ModeOutput, ModeState, mode_init, mode_step
from tubedagger.loop.metrics import NOT_SOLVED, iteration_metrics, run_totals, until_solved_nan
from tubedagger.loop.novice import MLP, Novice, NoviceState
from tubedagger.loop.params import EmptyParams, LoopParams, Params, RunParams, stack
from tubedagger.loop.drive import CompiledBatch, ProgressFn, compile_batch, run_batch
from tubedagger.loop.run import Program, make_program, make_run, vmap_grid
from tubedagger.loop.step import Decision, EpisodeState, StepRecord, decide, episode_start, executed_action

__all__ = [
    "Algorithm", "ALGORITHMS", "HGGate", "HGParams", "ensemble_doubt", "ThriftyGate", "ThriftyParams", "CompiledBatch", "compile_batch", "make_program", "Program", "run_batch", "BCGate", "Buffer", "buffer_add", "buffer_init", "DAGGER_SCHEDULES", "DAggerGate",
    "DAggerParams", "decide", "Decision", "discrepancy", "DistanceGate", "DistanceParams", "DoubtClassifier",
    "DoubtState", "EmptyParams", "ENSEMBLE_DOUBTS", "EnsembleGate", "EnsembleHysteresisGate",
    "EnsembleHysteresisParams", "EnsembleParams", "episode_start", "EpisodeState", "executed_action", "Gate",
    "GateScore", "get_algorithm", "HysteresisParams", "iteration_metrics", "LazyDistanceGate", "LazyDistanceParams",
    "LazyGate", "LazyParams", "LoopConfig",
    "LoopParams", "LoopSpec", "make_run", "member_spread", "MLP", "mode_init", "mode_step", "ModeOutput",
    "ModeState", "NoState", "NOT_SOLVED", "Novice", "NoviceState", "Params", "ProgressFn", "register",
    "run_totals", "RunParams", "SafeGate", "SafeParams", "sample_indices", "stack", "StepContext", "StepRecord",
    "TubeGate", "TubeParams", "unregister", "until_solved_nan", "vmap_grid",
]
