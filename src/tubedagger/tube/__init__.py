"""Reach-tubes: construction, the Tube type and its queries, files, exact containment.

See `tube.gotube` for the GoTube construction (initial sets, joint and
per-step statements, order and Lipschitz bounds), `tube.systems` for the
closed loops it runs on (an env + a policy, ODEs), `tube.tube` for the data type,
`tube.io` for files, `tube.containment` for the exact ellipsoid-in-ellipsoid
and ellipsoid-meets-box tests and `tube.plot` for figures.

This package imports nothing of the loop, the experts or the experiments:
turning an expert checkpoint into a tube is `tubedagger.experiments.expert_tube`.

Names are imported on first use (as in `tubedagger.experiments`), so that `tube.config` (the
CLI's options) and `tube.tube` load without the GoTube construction, scipy or the systems.
"""

import importlib

_NAMES = {
    "BOUNDS": "config",
    "HORIZON_RULES": "tube",
    "INITIAL_SETS": "config",
    "STATEMENTS": "config",
    "CertifyReport": "containment",
    "ClosedLoop": "systems",
    "CoverageWarning": "gotube",
    "GoTubeConfig": "config",
    "TubeReport": "gotube",
    "compute_tube": "gotube",
    "env_closed_loop": "systems",
    "initial_states": "gotube",
    "initial_trajectories": "gotube",
    "linear_closed_loop": "systems",
    "nn_pendulum": "systems",
    "ode_closed_loop": "systems",
    "tube_metadata": "gotube",
    "van_der_pol": "systems",
    "Tube": "tube",
    "TubeFileError": "io",
    "ball_tube": "tube",
    "boxes_intersect": "containment",
    "certify": "containment",
    "contains": "tube",
    "ellipsoid_contained": "containment",
    "load_tube": "io",
    "load_tube_extras": "io",
    "log_volume": "tube",
    "memory_bytes": "io",
    "ratio": "tube",
    "save_tube": "io",
    "slice_index": "tube",
    "validate_tube": "tube",
    "volume": "tube",
}


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(importlib.import_module(f"tubedagger.tube.{_NAMES[name]}"), name)
    raise AttributeError(f"module 'tubedagger.tube' has no attribute {name!r}")


__all__ = sorted(_NAMES)
