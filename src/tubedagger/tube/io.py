"""Save and load tubes as plain .npz files (no pickle).

A tube file holds the float32 arrays t (T,), center (T, n), metric (T, n, n)
and radius (T,), plus a 0-d unicode array `metadata_json`: the caller's
metadata (for example {"env": "nav2d"}) merged with the format tag
{"format": "tubedagger-tube", "format_version": 2, "horizon_rule": ...}.
Optional per-step arrays (say the farthest sample of each step, for plots)
ride along as `extra_<name>` members, read back by `load_tube_extras`.

Metadata of a computed tube (`tube.gotube.tube_metadata`) names what the
tube claims: "statement" ("joint" | "per-step"), "initial_set" ("sphere" |
"ball" | "reset"), "bound", "samples", "gamma", "delta", "order_confidence",
"claim" (one sentence) and "converged". Version 1 files (written before
initial sets and joint statements existed) still load: every version-1 tube
that `compute_tube` wrote sampled the sphere and bounded each step on its
own, so a version-1 file with a "bound" key reads as statement "per-step",
initial set "sphere" (and "legacy_format": 1). A version-1 file without one
was not computed by GoTube and gets no statement.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from tubedagger.io_utils import atomic_output, read_npz
from tubedagger.tube.tube import COORDINATES, ENV_COORDINATES, Tube, validate_tube

FORMAT = "tubedagger-tube"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
ARRAYS = ("t", "center", "metric", "radius")
_RESERVED = ("format", "format_version", "horizon_rule")
_EXTRA = "extra_"


class TubeFileError(ValueError):
    """A tube file is missing, unreadable, or not the tube that was expected."""


def memory_bytes(horizon: int, dim: int) -> int:
    """Bytes of a float32 tube with `horizon` steps in dimension `dim`.

    horizon * (dim * dim + dim + 2) * 4: metric, centre, radius and time per
    step. A 1000-step humanoid tube (n = 244) takes 239,128,000 bytes, about
    239 MB (228 MiB), nearly all of it metrics.
    """
    if horizon < 1 or dim < 1:
        raise ValueError(f"horizon = {horizon}, dim = {dim}; both must be >= 1")
    return int(horizon) * (int(dim) * int(dim) + int(dim) + 2) * 4


def _metadata_json(tube: Tube, metadata: dict) -> str:
    if not isinstance(metadata, dict):
        raise ValueError(f"metadata must be a dict, got {type(metadata).__name__}")
    clash = sorted(set(metadata) & set(_RESERVED))
    if clash:
        raise ValueError(f"metadata keys {clash} are reserved for the file format; rename them")
    recorded = {} if tube.coordinates is None else {"coordinates": tube.coordinates}
    full = {**recorded, **metadata, "format": FORMAT, "format_version": FORMAT_VERSION,
            "horizon_rule": tube.horizon_rule}
    try:
        return json.dumps(full, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"metadata is not JSON-serialisable: {error}") from error


def _extra_arrays(tube: Tube, extras: dict | None) -> dict[str, np.ndarray]:
    arrays = {}
    for name, value in (extras or {}).items():
        array = np.asarray(value, np.float32)
        if not name.isidentifier() or array.ndim < 1 or array.shape[0] != tube.horizon:
            raise ValueError(f"extra {name!r} has shape {array.shape}; extras need identifier names and a "
                             f"leading axis of the tube's {tube.horizon} steps")
        if not np.isfinite(array).all():
            raise ValueError(f"extra {name!r} has non-finite values")
        arrays[_EXTRA + name] = array
    return arrays


def save_tube(tube: Tube, path: str | os.PathLike, metadata: dict, *, overwrite: bool = False,
              extras: dict | None = None) -> Path:
    """Write `tube` and its JSON-serialisable `metadata` to `path` (.npz); return the path.

    `extras` maps names to finite per-step arrays (T, ...) stored alongside.

    The file is written to a temporary sibling and renamed into place, so an
    interrupted save leaves nothing behind; an existing file raises
    FileExistsError unless `overwrite`. The tube is validated first.
    """
    validate_tube(tube)
    text = _metadata_json(tube, metadata)
    arrays = {name: np.asarray(getattr(tube, name), np.float32) for name in ARRAYS}
    arrays.update(_extra_arrays(tube, extras))
    path = Path(path)
    with atomic_output(path, overwrite=overwrite) as tmp:
        # Through a file handle: given a name, numpy.savez appends ".npz".
        with open(tmp, "wb") as handle:
            np.savez(handle, metadata_json=np.array(text, dtype=np.str_), **arrays)
    return path


def _read_metadata(npz, path: Path) -> dict:
    if "metadata_json" not in npz:
        raise TubeFileError(f"{path} has no metadata_json; not a tube file ({FORMAT})")
    raw = npz["metadata_json"]
    if raw.shape != () or raw.dtype.kind != "U":
        raise TubeFileError(f"{path}: metadata_json has shape {raw.shape} dtype {raw.dtype}; expected a 0-d unicode array")
    try:
        metadata = json.loads(str(raw))
    except json.JSONDecodeError as error:
        raise TubeFileError(f"{path}: metadata_json is not valid JSON ({error})") from error
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        found = metadata.get("format") if isinstance(metadata, dict) else type(metadata).__name__
        raise TubeFileError(f"{path} has format {found!r}; expected {FORMAT!r}")
    if metadata.get("format_version") not in READABLE_VERSIONS:
        raise TubeFileError(f"{path} has format_version {metadata.get('format_version')!r}; "
                            f"this version reads {', '.join(map(str, READABLE_VERSIONS))}")
    if metadata["format_version"] == 1 and "bound" in metadata:
        # What every version-1 compute_tube did: sphere starts, per-step bounds (see the module docstring).
        metadata.update(statement="per-step", initial_set="sphere", legacy_format=1)
    return metadata


def _read_arrays(npz, path: Path) -> dict[str, np.ndarray]:
    missing = [name for name in ARRAYS if name not in npz]
    if missing:
        raise TubeFileError(f"{path} lacks the arrays {missing}; a tube file holds {list(ARRAYS)}")
    arrays = {name: npz[name] for name in ARRAYS}
    for name, array in arrays.items():
        if array.dtype.kind != "f":
            raise TubeFileError(f"{path}: array {name!r} has dtype {array.dtype}; expected float32")
    return arrays


def _read(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    npz = read_npz(path, error=TubeFileError, what="tube .npz file")
    return _read_metadata(npz, path), _read_arrays(npz, path)


def load_tube(path: str | os.PathLike, *, expect_env: str | None = None,
              expect_dim: int | None = None) -> tuple[Tube, dict]:
    """Read a tube file written by `save_tube`; return (tube, metadata).

    The metadata is what was saved (the format keys removed). Raises
    TubeFileError (a ValueError) when the file is missing, corrupt, of
    another format or version, fails `validate_tube`, or belongs to another
    env than `expect_env` (metadata["env"]) or state dim than `expect_dim`.
    Never unpickles anything.
    """
    path = Path(path)
    if not path.is_file():
        raise TubeFileError(f"no tube file at {path}")
    metadata, arrays = _read(path)
    horizon_rule = metadata.pop("horizon_rule", None)
    for key in _RESERVED:
        metadata.pop(key, None)
    if not isinstance(horizon_rule, str):
        raise TubeFileError(f"{path}: horizon_rule = {horizon_rule!r} in metadata_json; expected a string")
    coordinates = metadata.get("coordinates")
    coordinates = ENV_COORDINATES.get(coordinates, coordinates)  # recorded tubes say "obs" / "obs+action"
    tube = Tube(**{name: jnp.asarray(array, jnp.float32) for name, array in arrays.items()}, horizon_rule=horizon_rule,
                coordinates=coordinates if coordinates in COORDINATES else None)
    try:
        validate_tube(tube)
    except ValueError as error:
        raise TubeFileError(f"{path} holds an invalid tube: {error}") from error
    if expect_env is not None and metadata.get("env") != expect_env:
        raise TubeFileError(f"{path} is a tube for env {metadata.get('env')!r}, expected {expect_env!r}")
    if expect_dim is not None and tube.dim != expect_dim:
        raise TubeFileError(f"{path} is a tube of state dim {tube.dim}, expected {expect_dim}")
    return tube, metadata


def load_tube_extras(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The extra per-step arrays saved with a tube (name -> array), empty if none."""
    path = Path(path)
    if not path.is_file():
        raise TubeFileError(f"no tube file at {path}")
    arrays = read_npz(path, error=TubeFileError, what="tube .npz file")
    return {name[len(_EXTRA):]: array for name, array in arrays.items() if name.startswith(_EXTRA)}
