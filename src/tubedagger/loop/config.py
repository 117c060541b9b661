"""Static configuration of the interactive loop: shapes, counts and flags.

`LoopConfig` holds everything that fixes array shapes or the traced program;
changing it recompiles. The vmappable floats live in `loop.params`
(`LoopParams`: σ) and in each gate's own `Params` (β±, τ, ...), so a grid of
them (and of seeds) runs as one compiled program.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Literal, Optional

import tyro  # field metavars only: the command line builds its options from these fields

OptionalInt = Annotated[Optional[int], tyro.conf.arg(metavar="INT")]

OBS_NORMALIZERS = ("none", "demos", "expert")

DEFAULT_SIGMA = 0.1
"""σ, the std of the noise on the expert's executed actions in the loop's [-1, 1] units (`LoopParams.sigma`):
the one default every command, sweep, host run, diagnosis and gate-quality check starts from."""


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """Static configuration of one interactive-imitation run (see `make_run`)."""

    iterations: int = 10
    """Iteration budget of Algorithm 1; each trains the novice, evaluates it, then collects."""
    stop_after_solved: OptionalInt = 3
    """Algorithm 1's "while not converged": stop once the novice alone has reached the solved reward in this
    many consecutive evaluations (later iterations are masked inside the compiled program); None runs the
    whole budget. 3, so that one lucky evaluation does not end a run."""
    episode_length: OptionalInt = None
    """T, steps per collection and evaluation episode; None takes `env.episode_length`."""
    collect_episodes: int = 1
    """Gated episodes collected per iteration, in parallel (Algorithm 1: one)."""
    eval_episodes: int = 8
    """E, episodes of the novice alone per evaluation, from the env's reset distribution."""
    expert_episodes: int = 4
    """Expert demonstrations that seed the dataset (ignored when `make_run` gets `demos`)."""
    buffer_capacity: OptionalInt = None
    """Dataset capacity in (state, expert action) pairs; None fits every label the run can make."""
    label_all: bool = False
    """Label every visited state of a collection episode (classic DAgger), not only the supervised ones."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the novice MLP."""
    obs_normalizer: Literal["none", "demos", "expert"] = "none"
    """Input scaling of the novice and the doubt classifier: "none" (the default: the observations as
    the env gives them), "demos" (mean/std of the demonstration states, std floored at 1e-3) or
    "expert" (the expert's running observation statistics from its PPO training: privileged
    information the paper does not mention and a human or recorded expert does not have).
    The default is the better of the two that need no privileged input, measured on the demo
    (BENCHMARKS-HISTORY.md "The novice's inputs"): a stable expert's demonstrations are nearly constant, so
    their std scales any deviation up a thousandfold, and BC from 2 of them reaches 11 instead of
    1000. The compiled loop and the host driver both read this one default."""
    train_steps: int = 200
    """Adam steps on the aggregated dataset per iteration."""
    batch_size: int = 256
    """Minibatch size (sampled uniformly with replacement from the dataset)."""
    learning_rate: float = 1e-3
    """Adam learning rate of the novice."""
    warm_start: bool = True
    """Continue from the previous novice each iteration; False retrains from scratch (fresh init)."""
    action_low: float = -1.0
    """Lower action bound (Brax actions live in [-1, 1]); executed actions are clipped to it."""
    action_high: float = 1.0
    """Upper action bound."""
    solved_reward: Annotated[Optional[float], tyro.conf.arg(metavar="RETURN")] = None
    """Evaluation reward that counts as solved; None takes the expert's env spec."""

    def __post_init__(self):
        for name in ("iterations", "collect_episodes", "eval_episodes", "train_steps", "batch_size"):
            value = getattr(self, name)
            if not (_is_int(value) and value >= 1):
                raise ValueError(f"LoopConfig.{name} = {value!r}; must be an int >= 1")
        if not (_is_int(self.expert_episodes) and self.expert_episodes >= 0):
            raise ValueError(f"LoopConfig.expert_episodes = {self.expert_episodes!r}; must be an int >= 0")
        for name in ("episode_length", "buffer_capacity", "stop_after_solved"):
            value = getattr(self, name)
            if value is not None and not (_is_int(value) and value >= 1):
                raise ValueError(f"LoopConfig.{name} = {value!r}; must be None or an int >= 1")
        if self.obs_normalizer not in OBS_NORMALIZERS:
            raise ValueError(f"LoopConfig.obs_normalizer = {self.obs_normalizer!r}; allowed: {', '.join(OBS_NORMALIZERS)}")
        if not self.action_low < self.action_high:
            raise ValueError(f"LoopConfig.action_low = {self.action_low} must be < action_high = {self.action_high}")
        if not self.learning_rate > 0:
            raise ValueError(f"LoopConfig.learning_rate = {self.learning_rate}; must be > 0")
        if not all(_is_int(h) and h >= 1 for h in self.hidden_sizes):
            raise ValueError(f"LoopConfig.hidden_sizes = {self.hidden_sizes!r}; must be ints >= 1")
        if self.solved_reward is not None and (isinstance(self.solved_reward, bool)
                                               or not isinstance(self.solved_reward, (int, float))
                                               or not math.isfinite(self.solved_reward)):
            raise ValueError(f"LoopConfig.solved_reward = {self.solved_reward!r}; must be None or a finite number")
        for name in ("learning_rate", "action_low", "action_high"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"LoopConfig.{name} = {value!r}; must be a finite number")
