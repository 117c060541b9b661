"""Reach-tubes: construction, the Tube type and its queries, files, exact containment.

See `tube.gotube` for the GoTube construction (initial sets, joint and
per-step statements, order and Lipschitz bounds), `tube.systems` for the
closed loops it runs on (an env + a policy, ODEs), `tube.tube` for the data type,
`tube.io` for files, `tube.containment` for the exact ellipsoid-in-ellipsoid
and ellipsoid-meets-box tests and `tube.plot` for figures.

This package imports nothing of the loop, the experts or the experiments:
turning an expert checkpoint into a tube is `tubedagger.experiments.expert_tube`.
"""

from tubedagger.tube.containment import CertifyReport, boxes_intersect, certify, ellipsoid_contained
from tubedagger.tube.gotube import (
    BOUNDS,
    STATEMENTS,
    CoverageWarning,
    GoTubeConfig,
    TubeReport,
    compute_tube,
    initial_states,
    initial_trajectories,
    tube_metadata,
)
from tubedagger.tube.systems import (
    INITIAL_SETS,
    ClosedLoop,
    env_closed_loop,
    linear_closed_loop,
    nn_pendulum,
    ode_closed_loop,
    van_der_pol,
)
from tubedagger.tube.io import TubeFileError, load_tube, load_tube_extras, memory_bytes, save_tube
from tubedagger.tube.tube import (
    HORIZON_RULES,
    Tube,
    ball_tube,
    contains,
    log_volume,
    ratio,
    slice_index,
    validate_tube,
    volume,
)

__all__ = [
    "BOUNDS",
    "HORIZON_RULES",
    "INITIAL_SETS",
    "STATEMENTS",
    "CertifyReport",
    "ClosedLoop",
    "CoverageWarning",
    "GoTubeConfig",
    "TubeReport",
    "compute_tube",
    "env_closed_loop",
    "initial_states",
    "initial_trajectories",
    "linear_closed_loop",
    "nn_pendulum",
    "ode_closed_loop",
    "tube_metadata",
    "van_der_pol",
    "Tube",
    "TubeFileError",
    "ball_tube",
    "boxes_intersect",
    "certify",
    "contains",
    "ellipsoid_contained",
    "load_tube",
    "load_tube_extras",
    "log_volume",
    "memory_bytes",
    "ratio",
    "save_tube",
    "slice_index",
    "validate_tube",
    "volume",
]
