"""Analytic experts shipped as policy experts (`experts.policy_expert`): laws that solve a task without training.

MuJoCo Playground's published PPO configs are sized for a GPU (BENCHMARKS-HISTORY.md "MuJoCo Playground on a CPU"), but
two of its DM Control tasks are solved by a PD law, so a sweep runs on them from expert to report on a CPU:

| name | env | law |
|---|---|---|
| `CARTPOLE_BALANCE_PD` | `playground_CartpoleBalance` | u = 10 θ + θ' + x + x' on the pole angle θ = atan2(sin, cos) |
| `POINT_MASS_PD` | `playground_PointMass` | u = −20 p − 3 v towards the target at the origin |

Name them as `expert = "tubedagger.experts.analytic:CARTPOLE_BALANCE_PD"` in a sweep file (`docs/playground-
cartpole.toml`), or `--expert ...` for `tube compute`, `eval-expert` and `play`. Building them imports no
Playground; the envs need it (`pip install -e ".[playground]"`). Their returns are measured by
`tests/envs/test_playground_experts.py` (`-m slow`) and stated in docs/envs.md.
"""

from __future__ import annotations

import jax.numpy as jnp

from tubedagger.experts.policy_expert import PolicyExpert

CARTPOLE_GAINS = (10.0, 1.0, 1.0, 1.0)
"""Gains on the pole angle, its angular velocity, the cart position and the cart velocity."""

POINT_MASS_GAINS = (20.0, 3.0)
"""Gains on the position and the velocity of the point (the target is the origin)."""


def cartpole_balance_pd(obs, key):
    """obs (5,) = (cart x, cos θ, sin θ, x', θ') -> (1,) force in [-1, 1]."""
    x, cos, sin, x_dot, theta_dot = obs
    kp, kd, kx, kv = CARTPOLE_GAINS
    return jnp.clip(jnp.array([kp * jnp.arctan2(sin, cos) + kd * theta_dot + kx * x + kv * x_dot]), -1.0, 1.0)


def point_mass_pd(obs, key):
    """obs (4,) = (position (2,), velocity (2,)) -> (2,) actuator commands in [-1, 1]."""
    kp, kd = POINT_MASS_GAINS
    return jnp.clip(-kp * obs[:2] - kd * obs[2:4], -1.0, 1.0)


CARTPOLE_BALANCE_PD = PolicyExpert(act=cartpole_balance_pd, env_name="playground_CartpoleBalance", obs_size=5,
                                   action_size=1, identity=f"cartpole-balance PD {CARTPOLE_GAINS} v1")
POINT_MASS_PD = PolicyExpert(act=point_mass_pd, env_name="playground_PointMass", obs_size=4, action_size=2,
                             identity=f"point-mass PD {POINT_MASS_GAINS} v1")
