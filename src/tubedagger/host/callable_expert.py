"""Experts of the host driver: any callable `obs (obs_size,) -> action (action_size,)`, numpy in and out.

An expert acts in the env's own action units (the Box of `env.action_space`).
It may block for as long as it likes (a person at a joystick, a planner):
the driver calls it only when the gate needs it, and never inside jit.

    expert = load_expert_callable("my_pkg.controllers:mpc", env)

A `module:callable` names either

* an expert: called as expert(obs) -> action; or
* a factory, marked with `@expert_factory`: called once as factory(env) and
  returning the expert (for experts that need the env's spaces, e.g. to
  scale a [-1, 1] policy to the env's bounds).

'sb3:PATH.zip' names a Stable-Baselines3 model instead (`host.sb3_expert`,
with its VecNormalize statistics as `vecnormalize`).

An expert may carry `obs_mean` and `obs_std` attributes ((obs_size,) each,
the observation statistics it was trained with): the driver then scales the
novice's inputs with them (`HostConfig.obs_normalizer = "expert"`).

An expert that decides itself when to take over (HG-DAgger's human,
`loop.hg`) answers `Intervention(action, take_over)` (or a plain
`(action, bool)` tuple): `take_over` True means "I act at this step",
False "the novice may act". Gates other than HG-DAgger's ignore the flag.

Every answer is checked (`checked_action`): its shape must be the action
space's, its values finite and inside the bounds. An expert that raises is
wrapped in an `ExpertError` naming the step, so a run stops with the cause.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from tubedagger.host.spaces import ActionBox
from tubedagger.host.user_code import resolve_callable

ExpertFn = Callable[[np.ndarray], np.ndarray]

BOUND_TOLERANCE = 1e-6
"""Relative slack (of high − low) allowed outside the bounds: float32 round-off of an expert that clips
(`ActionBox.accept_low/accept_high` hold the bounds with it)."""


class Intervention(NamedTuple):
    """An expert's answer with its own decision: its action, and whether it takes over (acts) at this step."""

    action: Any
    take_over: bool


def split_answer(answer: Any) -> tuple[Any, bool | None]:
    """(the action, the expert's take-over flag or None) of an expert's answer."""
    if isinstance(answer, tuple) and len(answer) == 2 and isinstance(answer[1], (bool, np.bool_)):
        return answer[0], bool(answer[1])
    return answer, None


class ExpertError(RuntimeError):
    """The expert raised (or returned something unusable) during a run; the run stops, what it kept is saved."""


def expert_factory(fn: Callable[[Any], ExpertFn]) -> Callable[[Any], ExpertFn]:
    """Mark `fn(env) -> expert` as a factory for `load_expert_callable`."""
    fn.tubedagger_expert_factory = True
    return fn


def load_expert_callable(expert: str | ExpertFn, env, *, vecnormalize: str | Path | None = None) -> ExpertFn:
    """The expert named by `expert` ('module:callable', 'sb3:PATH.zip' or a callable), factories applied to
    `env`. `vecnormalize`: an 'sb3:' model's VecNormalize pickle (ValueError with any other expert)."""
    from tubedagger.host.sb3_expert import SB3Expert, sb3_paths

    if sb3_paths(expert, vecnormalize) is not None:  # checks the files; refuses --vecnormalize without sb3:
        return SB3Expert(expert, env, vecnormalize=vecnormalize)
    target = resolve_callable(expert) if isinstance(expert, str) else expert
    if not callable(target):
        raise ValueError(f"expert {target!r} is not callable; allowed: a callable obs -> action or 'module:callable'")
    if getattr(target, "tubedagger_expert_factory", False):
        try:
            made = target(env)
        except Exception as error:  # user code: one line naming it, not a traceback
            raise ValueError(f"expert factory {expert!r} raised {type(error).__name__}: {error}") from None
        if not callable(made):
            raise ValueError(f"expert factory {expert!r} returned a {type(made).__name__}, not a callable")
        return made
    return target


def checked_action(action: Any, box: ActionBox, *, where: str) -> np.ndarray:
    """The expert's answer as a float64 (action_size,) array; ValueError unless it fits the action space.

    `where` says which call it was (for the message).
    """
    if isinstance(action, np.ndarray) and action.shape == (box.size,):
        # The common case in one pass: NaN fails both comparisons, so this also checks finiteness.
        if (action >= box.accept_low).all() and (action <= box.accept_high).all():
            return np.minimum(np.maximum(action, box.low), box.high)
    if action is None:
        raise ValueError(f"expert returned None {where}; allowed: an action of shape ({box.size},) in the env's "
                         "own units (did the callable forget to return it?)")
    try:
        array = np.asarray(action, np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"expert returned {action!r} {where}: not a numeric array ({error})") from None
    if array.shape != (box.size,):
        if array.size == box.size and array.ndim <= 2:  # (1, a), (a, 1) or a scalar for a = 1: accept, flattened
            array = array.reshape(box.size)
        else:
            raise ValueError(f"expert returned an action of shape {array.shape} {where}; the env's action space "
                             f"has shape ({box.size},)")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"expert returned a non-finite action {array.tolist()} {where}")
    slack = BOUND_TOLERANCE * (box.high - box.low)
    outside = (array < box.low - slack) | (array > box.high + slack)
    if np.any(outside):
        i = int(np.argmax(outside))
        raise ValueError(f"expert returned action[{i}] = {array[i]:g} {where}, outside the env's action bounds "
                         f"[{box.low[i]:g}, {box.high[i]:g}]; allowed: actions in the env's own units "
                         f"(low={box.low.tolist()}, high={box.high.tolist()})")
    return np.clip(array, box.low, box.high)


def ask(expert: ExpertFn, obs: np.ndarray, box: ActionBox, *, where: str) -> np.ndarray:
    """One expert query: the checked action in env units (action_size,). ExpertError when the expert raises
    or answers with something that does not fit the action space. A take-over flag is dropped (`ask_flagged`
    keeps it)."""
    return ask_flagged(expert, obs, box, where=where)[0]


def ask_flagged(expert: ExpertFn, obs: np.ndarray, box: ActionBox, *, where: str) -> tuple[np.ndarray, bool | None]:
    """One expert query: (the checked action, the expert's take-over flag or None: see `Intervention`)."""
    try:
        answer = expert(np.array(obs, copy=True))  # a copy: an expert may keep or change what it is given
    except KeyboardInterrupt:
        raise
    except Exception as error:
        raise ExpertError(f"the expert raised {where}: {type(error).__name__}: {error}") from error
    action, take_over = split_answer(answer)
    try:
        return checked_action(action, box, where=where), take_over
    except ValueError as error:
        raise ExpertError(str(error)) from None


def normalizer_of(expert: ExpertFn, obs_size: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(obs_mean, obs_std) from the expert's `obs_mean`, `obs_std` attributes, or None when it has none."""
    mean, std = getattr(expert, "obs_mean", None), getattr(expert, "obs_std", None)
    if mean is None or std is None:
        return None
    mean, std = np.asarray(mean, np.float32).reshape(-1), np.asarray(std, np.float32).reshape(-1)
    if mean.shape != (obs_size,) or std.shape != (obs_size,):
        raise ValueError(f"expert obs_mean/obs_std have shapes {mean.shape}, {std.shape}; expected ({obs_size},) "
                         "each, the env's observation size")
    return mean, std
