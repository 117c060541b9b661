"""A Stable-Baselines3 model as a host expert: `--expert sb3:PATH.zip [--vecnormalize PATH.pkl]`.

    expert = load_expert_callable("sb3:ppo_pendulum.zip", env, vecnormalize="vecnormalize.pkl")
    action = expert(obs)       # (obs_size,) -> (action_size,), in the env's units

The expert is the model's deterministic policy, `model.predict(obs,
deterministic=True)`, on the CPU. For a Box action space SB3's `predict`
already answers in the env's units: a policy that squashes its output
(SAC, TD3, DDPG: tanh) is unscaled from [-1, 1] to the action space's
[low, high]; the others (PPO, A2C: a Gaussian's mean) are clipped into it.
The answer then goes through the checks every host expert's does
(`callable_expert.checked_action`: shape, finiteness, bounds).

A model trained inside `VecNormalize` saw normalised observations; with its
pickle (`VecNormalize.save`) the expert normalises each observation by that
object's own `normalize_obs` (clip((obs − obs_rms.mean) / sqrt(obs_rms.var +
epsilon), ±clip_obs), float32), the statistics frozen as saved. The pickle is
unpickled directly rather than through `VecNormalize.load`, which needs a
vector env to wrap; `normalize_obs` reads none. Its statistics are also the
expert's `obs_mean`, `obs_std` (sqrt(var + epsilon)), so `--obs-normalizer
expert` scales the novice's inputs as the model's were (without the clip).

The algorithm is read from the zip: its `policy_class` is one of an SB3
algorithm's policies (`policy_aliases`); PPO and A2C (both actor-critic
policies) are told apart by PPO's `clip_range`, TD3 and DDPG (TD3's policies)
by DDPG's policy delay 1 and target-noise clip 0. Whichever of a pair it
loads as, `predict` is the same: the pairs share their policy classes.

Both files are pickles: an SB3 zip holds cloudpickled objects (its policy
class, spaces, schedules) and a VecNormalize file is a pickle, and loading
either runs code from the file. Load only files you trust.

torch and stable_baselines3 are imported inside the functions that load a
model (`pip install -e ".[sb3]"`): the base install needs neither.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from tubedagger.host.spaces import env_sizes

PREFIX = "sb3:"
"""The expert spec's prefix: 'sb3:PATH.zip'."""

ALGORITHMS = ("PPO", "A2C", "SAC", "TD3", "DDPG")
"""The SB3 algorithm classes an `sb3:` expert loads."""

INSTALL = 'pip install -e ".[sb3]"'

# Schedules are cloudpickled functions that may not unpickle under another Python, and `predict` reads none of
# them: replaced on load, as the RL Zoo does for its `enjoy` script.
_INFERENCE_OBJECTS = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0}


def is_sb3_spec(expert: Any) -> bool:
    """Whether `expert` names an SB3 model ('sb3:PATH.zip')."""
    return isinstance(expert, str) and expert.startswith(PREFIX)


def sb3_paths(expert: Any, vecnormalize: str | Path | None) -> tuple[Path, Path | None] | None:
    """(model zip, VecNormalize pickle or None) of an 'sb3:PATH.zip' expert, checked to exist and to be a zip
    and a file; None for any other expert (ValueError if `vecnormalize` is given with one). Imports nothing."""
    if not is_sb3_spec(expert):
        if vecnormalize is not None:
            raise ValueError(f"--vecnormalize {vecnormalize} given with expert {expert!r}; allowed only with a "
                             "Stable-Baselines3 model, sb3:PATH.zip")
        return None
    path = Path(expert[len(PREFIX):])
    if not str(path) or not path.is_file():
        raise ValueError(f"expert {expert!r}: no such file {str(path)!r}; allowed: sb3:PATH.zip, a model saved by "
                         "Stable-Baselines3's model.save")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"expert {expert!r}: {path} is not a zip file; allowed: sb3:PATH.zip, a model saved by "
                         "Stable-Baselines3's model.save")
    if vecnormalize is None:
        return path, None
    stats = Path(vecnormalize)
    if not stats.is_file():
        raise ValueError(f"--vecnormalize {vecnormalize}: no such file; allowed: a pickle saved by "
                         "Stable-Baselines3's VecNormalize.save")
    return path, stats


def _import_sb3(expert: str):
    try:
        import stable_baselines3
    except ModuleNotFoundError:
        raise ValueError(f"expert {expert!r} needs Stable-Baselines3, which is not installed; {INSTALL}") from None
    return stable_baselines3


def algorithm_class(path: Path, expert: str):
    """The SB3 algorithm class that saved the zip at `path` (see the module docstring); ValueError naming the
    file and the allowed classes when its policy is none of theirs."""
    sb3 = _import_sb3(expert)
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        data, _, _ = load_from_zip_file(path, device="cpu", custom_objects=_INFERENCE_OBJECTS)
    except Exception as error:  # a zip without SB3's entries, or one they do not unpickle from
        raise ValueError(f"expert {expert!r}: {path} is not a Stable-Baselines3 model ({type(error).__name__}: "
                         f"{error})") from None
    if data is None:
        raise ValueError(f"expert {expert!r}: {path} is not a Stable-Baselines3 model (it has no 'data' entry); "
                         "allowed: sb3:PATH.zip, a model saved by Stable-Baselines3's model.save")
    policy = data.get("policy_class")
    names = [name for name in ALGORITHMS
             if isinstance(policy, type) and any(issubclass(policy, known) for known in
                                                 getattr(sb3, name).policy_aliases.values())]
    # Two pairs share their policy classes: PPO and A2C, TD3 and DDPG (a TD3 subclass). Their saved data tells
    # them apart: PPO's clip range; DDPG's single policy delay and zero target-noise clip (its constructor's).
    if "PPO" in names:
        names = ["PPO" if "clip_range" in data else "A2C"]
    elif "TD3" in names:
        ddpg = data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0
        names = ["DDPG" if ddpg else "TD3"]
    if not names:
        found = getattr(policy, "__qualname__", None) or type(policy).__name__
        raise ValueError(f"expert {expert!r}: {path} holds a model of policy class {found}, which none of the "
                         f"allowed algorithms uses; allowed: {', '.join(ALGORITHMS)} (Stable-Baselines3)")
    return getattr(sb3, names[0])


def _check_spaces(expert: str, model, obs_size: int, box) -> None:
    """The model's observation and action Boxes against the env's: same sizes, same action bounds."""
    from gymnasium import spaces

    obs_space, act_space = model.observation_space, model.action_space
    if not isinstance(obs_space, spaces.Box) or obs_space.shape != (obs_size,):
        raise ValueError(f"expert {expert!r} takes observations {obs_space}, but the env's have shape ({obs_size},); "
                         "allowed: a model trained on this env")
    if not isinstance(act_space, spaces.Box) or act_space.shape != (box.size,):
        raise ValueError(f"expert {expert!r} answers actions {act_space}, but the env's have shape ({box.size},); "
                         "allowed: a model trained on this env")
    low, high = np.asarray(act_space.low, np.float64), np.asarray(act_space.high, np.float64)
    # Same shape, other bounds: the answers would be in the model's units, not the env's (e.g. a model
    # trained behind a RescaleAction wrapper), and many would still pass the bounds check.
    if not (np.allclose(low, box.low) and np.allclose(high, box.high)):
        raise ValueError(f"expert {expert!r} answers actions in [{low.tolist()}, {high.tolist()}], but the env's "
                         f"bounds are [{box.low.tolist()}, {box.high.tolist()}]; allowed: a model trained on this "
                         "env's action space (its own units)")


def load_vecnormalize(path: Path, obs_size: int):
    """The VecNormalize object pickled at `path` (its observation statistics checked to be (obs_size,)); it
    runs the pickle's code. ValueError naming the file when it is no VecNormalize of this env's size."""
    import pickle

    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with open(path, "rb") as file:
            stats = pickle.load(file)
    except Exception as error:  # not a pickle, a cut one, or one whose classes do not import
        raise ValueError(f"--vecnormalize {path}: cannot unpickle it ({type(error).__name__}: {error}); allowed: a "
                         "pickle saved by Stable-Baselines3's VecNormalize.save") from None
    if not isinstance(stats, VecNormalize):
        raise ValueError(f"--vecnormalize {path} holds a {type(stats).__name__}, not a VecNormalize; allowed: a "
                         "pickle saved by Stable-Baselines3's VecNormalize.save")
    if stats.norm_obs:
        if not isinstance(stats.obs_rms, RunningMeanStd):
            raise ValueError(f"--vecnormalize {path} normalises a Dict observation; allowed: statistics of a flat "
                             f"Box observation of shape ({obs_size},)")
        shape = tuple(np.shape(stats.obs_rms.mean))
        if shape != (obs_size,):
            raise ValueError(f"--vecnormalize {path} holds observation statistics of shape {shape}, but the env's "
                             f"observations have shape ({obs_size},); allowed: the VecNormalize the model was "
                             "trained with, on this env")
    return stats


class SB3Expert:
    """An SB3 model's deterministic policy as a host expert, in the env's action units (module docstring).

    Attributes:
      model: the loaded SB3 algorithm (its `policy` on the CPU).
      algorithm: the class's name ("PPO", "SAC", ...).
      vecnormalize: the VecNormalize object whose `normalize_obs` the observations go through, or None.
      obs_mean, obs_std: (obs_size,) float32 VecNormalize's obs_rms.mean and sqrt(var + epsilon); only with a
        VecNormalize that normalises observations (the driver's `obs_normalizer = "expert"`).
    """

    def __init__(self, expert: str, env, *, vecnormalize: str | Path | None = None):
        path, stats_path = sb3_paths(expert, vecnormalize)
        obs_size, box = env_sizes(env)
        cls = algorithm_class(path, expert)
        try:
            self.model = cls.load(path, device="cpu", custom_objects=_INFERENCE_OBJECTS)
        except Exception as error:  # SB3's own refusal (a missing entry, a state dict of other shapes)
            raise ValueError(f"expert {expert!r}: {cls.__name__}.load({str(path)!r}) failed "
                             f"({type(error).__name__}: {error})") from None
        self.algorithm = cls.__name__
        _check_spaces(expert, self.model, obs_size, box)
        self.vecnormalize = None if stats_path is None else load_vecnormalize(stats_path, obs_size)
        if self.vecnormalize is not None and self.vecnormalize.norm_obs:
            rms, eps = self.vecnormalize.obs_rms, self.vecnormalize.epsilon
            self.obs_mean = np.asarray(rms.mean, np.float32)
            self.obs_std = np.sqrt(np.asarray(rms.var, np.float64) + eps).astype(np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """obs (obs_size,) in the env's units -> action (action_size,) in the env's units (SB3's predict)."""
        if self.vecnormalize is not None:
            obs = self.vecnormalize.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return action
