"""Ready-made experts for Gymnasium envs (pass them as `module:callable`).

`brax_inverted_pendulum`: the package's shipped Brax PPO expert for
inverted_pendulum, transferred to Gymnasium's `InvertedPendulum-v5`. The two
envs load the same MJCF model (a cart on a rail, gear 100, ctrlrange ±3);
they differ in the integrator (Gymnasium RK4, Brax's generalized pipeline
Euler), both step 2 frames of 0.02 s. What the transfer needs:

* observation order: both are concat(qpos, qvel) = (cart x, pole angle,
  cart velocity, pole angular velocity), so observations pass as they are;
* action scaling: the Brax policy acts in [-1, 1] and Brax maps that to the
  actuator's ctrlrange [-3, 3]; Gymnasium's action space *is* [-3, 3], so
  the expert returns low + (a + 1) (high − low) / 2 (= 3 a here).

Its return on InvertedPendulum-v5 is measured by
`tests/host/test_inverted_pendulum_slow.py` and stated in docs/host.md.

`brax_checkpoint_expert(path)` does the same for any Brax checkpoint whose
env has the same observation layout and a [-1, 1] policy, and
`shipped_expert` is the expert the package ships for a compiled env stepped
from the host (`host.compiled_env`: `host-run nav2d OUT --expert
tubedagger.host.experts:shipped_expert`).

`mujoco_state` is a state function (`host.state`, `--state-fn`): a MuJoCo
env's physical state concat(qpos, qvel), root position included, for tubes
over the state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tubedagger.host.callable_expert import expert_factory
from tubedagger.host.spaces import env_sizes


class BraxPolicyExpert:
    """A Brax PPO checkpoint's deterministic policy as a host expert, in the env's action units.

    Attributes:
      obs_mean, obs_std: (obs_size,) the checkpoint's observation normaliser (the driver's "expert" scaling).
    """

    def __init__(self, checkpoint: str | Path, env):
        import jax

        from tubedagger.experts import load_expert

        self.expert = load_expert(Path(checkpoint))
        obs_size, self.box = env_sizes(env)
        if (obs_size, self.box.size) != (self.expert.obs_size, self.expert.action_size):
            raise ValueError(f"checkpoint {checkpoint} has obs/action sizes ({self.expert.obs_size}, "
                             f"{self.expert.action_size}) but the env has ({obs_size}, {self.box.size})")
        policy = self.expert.policy(deterministic=True)
        key = jax.random.PRNGKey(0)  # a deterministic policy ignores it
        self._act = jax.jit(lambda obs: policy(obs, key))
        self.obs_mean = np.asarray(self.expert.normalizer.mean, np.float32)
        self.obs_std = np.asarray(self.expert.normalizer.std, np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """obs (obs_size,) -> action (action_size,) in the env's bounds."""
        unit = np.asarray(self._act(np.asarray(obs, np.float32)), np.float64)
        return self.box.from_unit(unit)


def brax_checkpoint_expert(path: str | Path):
    """A factory (for `load_expert_callable`) of the Brax checkpoint at `path`."""
    return expert_factory(lambda env: BraxPolicyExpert(path, env))


@expert_factory
def brax_inverted_pendulum(env) -> BraxPolicyExpert:
    """The shipped Brax inverted_pendulum expert on a Gymnasium InvertedPendulum env (see the module docstring)."""
    from tubedagger.experts import shipped_expert_path

    return BraxPolicyExpert(shipped_expert_path("inverted_pendulum"), env)


@expert_factory
def shipped_expert(env) -> BraxPolicyExpert:
    """The package's shipped expert of a registered compiled env stepped from the host (`host.compiled_env`:
    nav2d, inverted_pendulum); ValueError naming the envs it ships for, for any other env."""
    from tubedagger.experts import SHIPPED_EXPERTS, shipped_expert_path

    name = getattr(getattr(env, "unwrapped", env), "registry_name", None)
    if name not in SHIPPED_EXPERTS:
        raise ValueError(f"shipped_expert: env {name or type(getattr(env, 'unwrapped', env)).__name__!r} has no "
                         f"shipped expert; allowed: a compiled env stepped from the host, one of "
                         f"{', '.join(SHIPPED_EXPERTS)} (e.g. `host-run nav2d ...`)")
    return BraxPolicyExpert(shipped_expert_path(name), env)


class LQRExpert:
    """Discrete-time LQR about the upright rest state of a MuJoCo Gymnasium env whose observation is (qpos, qvel).

    The linearisation (A, B) is the env's own step (frame_skip MuJoCo steps
    with the model's integrator, RK4 for InvertedPendulum-v5), by central
    differences at x = 0, u = 0; the gain K solves the discrete algebraic
    Riccati equation for cost Σ x'Qx + u'Ru; the expert returns clip(−K obs)
    into the action bounds. Deterministic, and about 10 µs per call.

    Attributes:
      gain: (action_size, obs_size) K.
      closed_loop_radius: spectral radius of A − BK (< 1: locally stable).
    """

    def __init__(self, env, *, q: np.ndarray, r: np.ndarray, eps: float = 1e-5):
        import mujoco
        import scipy.linalg

        base = env.unwrapped
        model = getattr(base, "model", None)
        if model is None or not hasattr(base, "frame_skip"):
            raise ValueError(f"LQR expert needs a MuJoCo Gymnasium env (with .model and .frame_skip); got "
                             f"{type(base).__name__}")
        obs_size, self.box = env_sizes(env)
        nq, nv, nu = model.nq, model.nv, model.nu
        if obs_size != nq + nv or nu != self.box.size:
            raise ValueError(f"LQR expert needs observations (qpos, qvel) of size nq + nv = {nq + nv} and {nu} "
                             f"controls; the env has {obs_size} observations and {self.box.size} actions")
        data = mujoco.MjData(model)

        def step(x, u):
            mujoco.mj_resetData(model, data)
            data.qpos[:], data.qvel[:], data.ctrl[:] = x[:nq], x[nq:], u
            for _ in range(base.frame_skip):
                mujoco.mj_step(model, data)
            return np.concatenate([data.qpos, data.qvel])

        x0, u0 = np.zeros(nq + nv), np.zeros(nu)
        a = np.stack([(step(x0 + e, u0) - step(x0 - e, u0)) / (2 * eps) for e in eps * np.eye(nq + nv)], axis=1)
        b = np.stack([(step(x0, u0 + e) - step(x0, u0 - e)) / (2 * eps) for e in eps * np.eye(nu)], axis=1)
        p = scipy.linalg.solve_discrete_are(a, b, q, r)
        self.gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        self.closed_loop_radius = float(np.max(np.abs(np.linalg.eigvals(a - b @ self.gain))))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """obs (obs_size,) -> action (action_size,) = clip(−K obs) to the env's bounds."""
        return np.clip(-self.gain @ np.asarray(obs, np.float64), self.box.low, self.box.high)


LQR_PENDULUM_Q = (1.0, 10.0, 0.1, 0.1)
"""State cost diag(cart x, pole angle, cart velocity, pole angular velocity) of `lqr_inverted_pendulum`."""
LQR_PENDULUM_R = 0.1
"""Control cost of `lqr_inverted_pendulum` (per unit of the ±3 control)."""


@expert_factory
def lqr_inverted_pendulum(env) -> LQRExpert:
    """LQR for Gymnasium's InvertedPendulum-v5: Q = diag(1, 10, 0.1, 0.1), R = 0.1 (see `LQRExpert`)."""
    return LQRExpert(env, q=np.diag(LQR_PENDULUM_Q), r=np.array([[LQR_PENDULUM_R]]))


def mujoco_state(env) -> np.ndarray:
    """(nq + nv,) float64 concat(qpos, qvel) of a MuJoCo Gymnasium env (`env.unwrapped.data`): the state
    (`--state-fn tubedagger.host.experts:mujoco_state`). Unlike most MuJoCo observations it includes the root
    position (Hopper's, HalfCheetah's and Ant's observations leave out qpos[0] or qpos[:2])."""
    data = getattr(getattr(env, "unwrapped", env), "data", None)
    if data is None or not (hasattr(data, "qpos") and hasattr(data, "qvel")):
        raise ValueError(f"mujoco_state needs a MuJoCo Gymnasium env (env.unwrapped.data with qpos and qvel); got "
                         f"{type(getattr(env, 'unwrapped', env)).__name__}")
    return np.concatenate([np.asarray(data.qpos, np.float64), np.asarray(data.qvel, np.float64)])
