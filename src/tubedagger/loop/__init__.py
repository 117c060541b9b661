"""Interactive imitation (paper, Algorithm 1): one compiled loop, every algorithm a gate.

    from tubedagger.loop import LoopConfig, TubeGate, make_run
    run = make_run(env, expert, gate=TubeGate(tube=tube), config=LoopConfig(iterations=10))
    metrics = jax.jit(jax.vmap(run))(keys, hparams)   # hparams with (B,) leaves, keys (B, 2)

Modules: `config` (LoopConfig, HParams), `buffer` (the dataset), `novice`
(MLP / ensemble, MSE + Adam), `doubt` (the doubt classifier),
`hysteresis` (the mode logic), `gates`, `metrics`, `run`.
"""

from tubedagger.loop.buffer import Buffer, buffer_add, buffer_init, sample_indices
from tubedagger.loop.config import HParams, LoopConfig
from tubedagger.loop.doubt import DoubtClassifier, DoubtState
from tubedagger.loop.gates import (
    DAGGER_SCHEDULES,
    ENSEMBLE_DOUBTS,
    GATES,
    BCGate,
    DAggerGate,
    DistanceGate,
    EnsembleGate,
    Gate,
    GateScore,
    LazyGate,
    LoopSpec,
    SafeGate,
    StepContext,
    TubeGate,
    discrepancy,
    step_aligner,
)
from tubedagger.loop.hysteresis import ModeOutput, ModeState, mode_init, mode_step
from tubedagger.loop.metrics import NOT_SOLVED, iteration_metrics, run_totals, until_solved_nan
from tubedagger.loop.novice import MLP, Novice, NoviceState
from tubedagger.loop.run import ProgressFn, env_name_of, make_run, vmap_grid

__all__ = [
    "BCGate", "Buffer", "DAGGER_SCHEDULES", "DAggerGate", "DistanceGate", "DoubtClassifier", "DoubtState",
    "ENSEMBLE_DOUBTS", "EnsembleGate", "GATES", "Gate", "GateScore", "HParams", "LazyGate", "LoopConfig",
    "LoopSpec", "MLP", "ModeOutput", "ModeState", "NOT_SOLVED", "Novice", "NoviceState", "ProgressFn",
    "SafeGate", "StepContext", "TubeGate", "buffer_add", "buffer_init", "discrepancy", "env_name_of",
    "iteration_metrics", "make_run", "mode_init", "mode_step", "run_totals", "sample_indices",
    "step_aligner", "until_solved_nan", "vmap_grid",
]
