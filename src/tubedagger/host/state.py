"""The env's physical state on the host: a user's `state_fn(env) -> (state_size,)`, checked at every call.

Gymnasium envs expose no physical state, so a tube over the state (`Tube.coordinates` "state") needs a
function that reads it off the env:

    state_fn = load_state_fn("tubedagger.host.experts:mujoco_state")   # concat(qpos, qvel) of a MuJoCo env
    reader = StateReader(state_fn)

`state_fn(env)` is called on the host, never inside jit, after a reset or a
step, with the env whose observation the state belongs to: the env itself, or
for a `gymnasium.vector.SyncVectorEnv` each sub-env `env.envs[i]`. It returns
the physical state of that moment as a 1-D array of finite numbers; its first
answer fixes the size, every later one must have it (`checked_state`).

The host driver calls it only when the gate reads the state (`Gate.needs_state`),
at the live steps of collection episodes; `host-collect --state-fn` at every
live step of the recorded episodes.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from tubedagger.host.user_code import resolve_callable

StateFn = Callable[[Any], Any]
"""state_fn(env) -> (state_size,) finite numbers: the physical state the env's current observation belongs to."""

EXAMPLE = "tubedagger.host.experts:mujoco_state"
"""The shipped state function, named in messages."""
ALLOWED = "a 1-D array of finite numbers of one fixed size, e.g. np.concatenate([qpos, qvel])"
"""What a state function may return, in the words of every refusal."""


def load_state_fn(spec: str | StateFn) -> StateFn:
    """The state function named by `spec` ('module:callable', resolved like an expert) or `spec` itself."""
    target = resolve_callable(spec, what="state function", example=EXAMPLE) if isinstance(spec, str) else spec
    if not callable(target):
        raise ValueError(f"state function {target!r} is not callable; allowed: a callable env -> state or "
                         f"'module:callable', e.g. {EXAMPLE!r}")
    return target


def state_fn_name(fn: StateFn, spec: str | None = None) -> str:
    """How messages and metadata name the state function: its 'module:callable' (spec or qualified name)."""
    if spec is not None:
        return spec
    module, name = getattr(fn, "__module__", None), getattr(fn, "__qualname__", None)
    return f"{module}:{name}" if module and name else repr(fn)


def _shown(value: Any) -> str:
    """A short repr of a bad answer (a long array would flood the message)."""
    text = np.array2string(value, threshold=8) if isinstance(value, np.ndarray) else repr(value)
    text = " ".join(text.split())  # one line: a 2-D array's rows would break the CLI's one-line error
    return text if len(text) <= 200 else text[:197] + "..."


def checked_state(value: Any, *, size: int | None, name: str, where: str) -> np.ndarray:
    """The state function's answer as a new float64 (state_size,) array; ValueError naming the value unless it
    is a finite 1-D numeric array of `size` entries (None: any size >= 1, the first answer).

    `name` is the function's name, `where` the call ("at episode 3, step 7").
    """
    # The common case in one pass: a float vector of the size; NaN and inf fail isfinite.
    if (isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind == "f"
            and value.shape[0] == size and np.isfinite(value).all()):
        return np.array(value, np.float64)  # a copy: MuJoCo's qpos changes in place at the next step
    prefix = f"state function {name!r} returned {_shown(value)} {where}"
    if value is None:
        raise ValueError(f"{prefix}; allowed: {ALLOWED} (did the function forget to return it?)")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:  # a ragged list
        raise ValueError(f"{prefix}: not an array ({error}); allowed: {ALLOWED}") from None
    if array.dtype.kind not in "fiu":  # bools, strings, objects: not numbers of a state
        raise ValueError(f"{prefix}: not an array of numbers (dtype {array.dtype}); allowed: {ALLOWED}")
    if array.ndim != 1 or array.shape[0] == 0:
        raise ValueError(f"{prefix}: an array of shape {array.shape}; allowed: {ALLOWED}")
    if size is not None and array.shape[0] != size:
        raise ValueError(f"{prefix}: {array.shape[0]} numbers, but its first answer had {size}; allowed: {ALLOWED}")
    if not np.isfinite(array).all():
        bad = int(np.argmin(np.isfinite(array)))
        raise ValueError(f"{prefix}: state[{bad}] = {array[bad]} is not finite; allowed: {ALLOWED}")
    return np.array(array, np.float64)


def sub_envs(env) -> list:
    """The envs a state function is called with: [env] for a plain env, `env.envs` for a vector env."""
    if not hasattr(env, "num_envs"):
        return [env]
    envs = getattr(env, "envs", None)
    if envs is None:
        raise ValueError(f"a state function reads each sub-env of a vector env (env.envs), which "
                         f"{type(env).__name__} does not expose (an AsyncVectorEnv runs them in other processes); "
                         "allowed: a plain env or a gymnasium.vector.SyncVectorEnv")
    return list(envs)


class StateReader:
    """A state function (a callable or its 'module:callable') and the size its answers must have: the first
    answer's, or `size` when given."""

    def __init__(self, fn: StateFn | str, *, size: int | None = None):
        self.fn, self.size = load_state_fn(fn), size
        self.name = state_fn_name(self.fn, fn if isinstance(fn, str) else None)

    def read(self, env, index: np.ndarray, where: Callable[[int], str]) -> np.ndarray:
        """States (len(index), state_size) float64 of the rows `index` (ints) of `env` (plain or vector);
        `where(i)` names row i's call. ValueError when the function raises or answers something unusable."""
        envs = sub_envs(env)
        rows = []
        for i in index:
            try:
                value = self.fn(envs[i])
            except Exception as error:  # user code: say which call, keep the cause for a traceback
                raise ValueError(f"state function {self.name!r} raised {where(int(i))}: "
                                 f"{type(error).__name__}: {error}") from error
            rows.append(checked_state(value, size=self.size, name=self.name, where=where(int(i))))
            self.size = rows[-1].shape[0]
        return np.stack(rows) if rows else np.zeros((0, self.size or 0))

    def probe(self, env) -> int:
        """The state size, from one answer per sub-env after `reset(seed=0)`: the driver needs it before its
        first episode (to check the tube and compile). Every episode resets with its own seed afterwards,
        so this reset changes no episode."""
        envs = sub_envs(env)
        if hasattr(env, "num_envs"):
            env.reset(seed=[0] * len(envs))
        else:
            env.reset(seed=0)
        self.read(env, np.arange(len(envs)),
                  where=lambda i: f"after reset(seed=0) of env {i} (the driver's call that learns the state size)")
        return int(self.size)
