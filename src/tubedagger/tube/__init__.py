"""Reach-tubes: the Tube type and its queries, tube files, exact containment.

See `tube.tube` for the data type, `tube.io` for files and `tube.containment` for
the exact ellipsoid-in-ellipsoid and ellipsoid-meets-box tests.
"""

from tubedagger.tube.containment import CertifyReport, boxes_intersect, certify, ellipsoid_contained
from tubedagger.tube.io import TubeFileError, load_tube, memory_bytes, save_tube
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
    "HORIZON_RULES",
    "CertifyReport",
    "Tube",
    "TubeFileError",
    "ball_tube",
    "boxes_intersect",
    "certify",
    "contains",
    "ellipsoid_contained",
    "load_tube",
    "log_volume",
    "memory_bytes",
    "ratio",
    "save_tube",
    "slice_index",
    "validate_tube",
    "volume",
]
