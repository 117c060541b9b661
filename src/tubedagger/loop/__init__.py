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
`doubt` (the doubt classifier), `metrics`, `run`.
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
    EnsembleParams,
    Gate,
    GateScore,
    HysteresisParams,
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
)
from tubedagger.loop.hysteresis import ModeOutput, ModeState, mode_init, mode_step
from tubedagger.loop.metrics import NOT_SOLVED, iteration_metrics, run_totals, until_solved_nan
from tubedagger.loop.novice import MLP, Novice, NoviceState
from tubedagger.loop.params import EmptyParams, LoopParams, Params, RunParams, stack
from tubedagger.loop.run import ProgressFn, make_run, vmap_grid
from tubedagger.loop.step import Decision, EpisodeState, StepRecord, decide, episode_start, executed_action

__all__ = [
    "ALGORITHMS", "Algorithm", "BCGate", "Buffer", "DAGGER_SCHEDULES", "DAggerGate", "DAggerParams", "Decision",
    "DistanceGate", "DistanceParams", "DoubtClassifier", "DoubtState", "ENSEMBLE_DOUBTS", "EmptyParams",
    "EnsembleGate", "EnsembleParams", "EpisodeState", "Gate", "GateScore", "HysteresisParams", "LazyGate",
    "LazyParams", "LoopConfig", "LoopParams", "LoopSpec", "MLP", "ModeOutput", "ModeState", "NOT_SOLVED",
    "NoState", "Novice", "NoviceState", "Params", "ProgressFn", "RunParams", "SafeGate", "SafeParams",
    "StepContext", "StepRecord", "TubeGate", "TubeParams", "buffer_add", "buffer_init", "decide", "discrepancy",
    "episode_start", "executed_action", "get_algorithm", "iteration_metrics", "make_run", "mode_init",
    "mode_step", "register", "run_totals", "sample_indices", "stack", "unregister", "until_solved_nan",
    "vmap_grid",
]
