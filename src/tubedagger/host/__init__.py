"""TubeDAgger on envs the host steps (Gymnasium, simulators behind a Python API, real systems) with any expert.

    from tubedagger.host import HostDriver, HostRunSpec, run_host_experiment, load_expert_callable

Modules: `spaces` (Gymnasium spaces, the action box ↔ [-1, 1]), `user_code`
(the user's 'module:callable' names, imported with the working folder on the path),
`callable_expert` (expert callables: loading 'module:callable', checked answers, ExpertError),
`experts` (the shipped Brax expert transferred to Gymnasium, the shipped experts of compiled envs, LQR),
`compiled_env` (a registered compiled env behind Gymnasium's API: `host-run nav2d`),
`sb3_expert` (a Stable-Baselines3 model, 'sb3:PATH.zip', with its VecNormalize statistics),
`rollout` (episodes, each step through `loop.step`), `state` (state
functions: the env's physical state for tubes over it), `driver` (Algorithm 1:
`HostDriver`), `progress_file` (progress files, resume), `experiment` (cells
into a results store), `collect` (recording expert rollouts), `gym_play` (a host
policy's returns on a Gymnasium env, for `tubedagger play`), `toy` (a tiny env
for smoke tests), `teleop` (a person as the expert, `--expert browser`). See docs/host.md and docs/teleop.md.

Names are imported on first use, so that `gymnasium.make("tubedagger.host.toy:PointMass-v0")` does not import jax.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "HostDriver": "driver", "Demos": "driver",
    "HostRunSpec": "experiment", "run_host_experiment": "experiment",
    "ExpertError": "callable_expert", "load_expert_callable": "callable_expert",
    "expert_factory": "callable_expert", "SB3Expert": "sb3_expert",
    "collect_recordings": "collect",
    "load_state_fn": "state", "StateReader": "state",
    "ActionBox": "spaces", "make_gym_env": "spaces", "CompiledHostEnv": "compiled_env",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"tubedagger.host.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'tubedagger.host' has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
