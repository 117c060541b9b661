"""Closed-loop systems a reach-tube can be built for.

A `ClosedLoop` is a deterministic map from an initial state x0 (n,) to the
trajectory of the tube's coordinates y_0..y_{T-1}, shape (T, m). The tube
engine (`tube.gotube`) samples x0 on a sphere around `center0`, so the
trajectory function must be jittable, vmappable and differentiable in x0
(forward mode) when the Lipschitz bound is used.

Built in:
  * `env_closed_loop`: a Brax/nav2d env driven by a policy, in discrete time
    at the env's dt; x0 is the physical state (q, qd) set through
    `envs.state.reset_to`, y_t the observation (or observation + action).
  * `ode_closed_loop`: dx/dt = f(x) integrated with diffrax (Tsit5, adaptive
    steps), saved every dt; y_t = x(t).
  * `linear_closed_loop`: x_{t+1} = M x_t, whose tube radius is known exactly.
  * `van_der_pol` (GoTube's benchmark) and `nn_pendulum` (a pendulum under
    a small tanh-MLP controller whose weights this module fits itself).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

Trajectory = Callable[[jax.Array], jax.Array]
"""x0 (n,) -> y (T, m): the tube coordinates at steps 0..T-1."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class ClosedLoop:
    """A closed-loop system for tube construction (see the module docstring)."""

    name: str
    """Shown in summaries and stored in tube metadata."""
    center0: np.ndarray
    """(n,) float32, the centre of the ball of initial states."""
    horizon: int
    """T, the number of time steps (tube slices), step 0 included."""
    dt: float
    """Seconds between steps."""
    trajectory: Trajectory
    """x0 (n,) -> (T, m), jittable and vmappable."""
    coordinates: str
    """What y is: "observation", "observation+action" or "state"."""
    env: str | None = None
    """The env name for env systems (tube files are checked against it)."""
    metadata: dict = dataclasses.field(default_factory=dict)
    """Extra JSON-serialisable facts stored with the tube (expert hash, ...)."""
    output_size: int | None = None
    """m, when the builder knows it (no trace of `trajectory` needed); None: from its output shape."""

    def __post_init__(self):
        center = np.asarray(self.center0, np.float32)
        if center.ndim != 1 or center.shape[0] < 2:
            raise ValueError(f"center0 has shape {center.shape}; expected (n,) with n >= 2 "
                             "(a sphere of initial states needs at least 2 dimensions)")
        if int(self.horizon) < 1:
            raise ValueError(f"horizon = {self.horizon}; it must be >= 1")
        if not self.dt > 0:
            raise ValueError(f"dt = {self.dt}; it must be > 0")
        object.__setattr__(self, "center0", center)

    @property
    def state_dim(self) -> int:
        """n, the dimension of the initial states."""
        return int(self.center0.shape[0])

    @property
    def output_dim(self) -> int:
        """m, the dimension of the tube's coordinates."""
        if self.output_size is not None:
            return self.output_size
        return int(jax.eval_shape(self.trajectory, jnp.zeros(self.state_dim, jnp.float32)).shape[-1])

    def times(self) -> np.ndarray:
        """(T,) float32 seconds of each step."""
        return (np.arange(self.horizon) * self.dt).astype(np.float32)


def env_closed_loop(env, policy, *, horizon: int, with_action: bool = False, name: str | None = None,
                    env_name: str | None = None, metadata: dict | None = None) -> ClosedLoop:
    """An env under a deterministic policy `(obs, key) -> action` for `horizon` steps.

    x0 is the physical state (q, qd) of `envs.state`; the centre is the env's
    nominal initial state. y_t = obs_t (obs_size,), or concat(obs_t, a_t)
    (obs_size + action_size,) with `with_action`, where a_t = policy(obs_t).
    After an early termination (the ant falls, nav2d crashes) the state is
    held: the episode is over, and Brax physics stepped past it can diverge
    to NaN (seen with ant), which would poison the slice's metric. The
    trajectory keeps its shape (T, m) and repeats the last state's output.
    """
    from tubedagger.envs.registry import env_dt
    from tubedagger.envs.state import nominal_state, reset_to

    key = jax.random.PRNGKey(0)  # a deterministic policy ignores it

    def trajectory(x0):
        def step(state, _):
            action = policy(state.obs, key)
            y = jnp.concatenate([state.obs, action]) if with_action else state.obs
            stepped = env.step(state, action)
            ended = state.done > 0
            return jax.tree_util.tree_map(lambda old, new: jnp.where(ended, old, new), state, stepped), y

        _, ys = jax.lax.scan(step, reset_to(env, x0), None, length=horizon)
        return ys

    coordinates = "observation+action" if with_action else "observation"
    return ClosedLoop(name=name or env_name or type(env).__name__, center0=np.asarray(nominal_state(env)),
                      horizon=horizon, dt=env_dt(env), trajectory=trajectory, coordinates=coordinates,
                      env=env_name, metadata=dict(metadata or {}))


def checkpoint_hash(path) -> str:
    """sha256 of an expert checkpoint (a directory: every file's name and bytes, sorted; or one file)."""
    import hashlib
    from pathlib import Path

    path, digest = Path(path), hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for file in files:
        digest.update(file.relative_to(path).as_posix().encode() if path.is_dir() else b"")
        digest.update(file.read_bytes())
    return digest.hexdigest()


def expert_closed_loop(expert, *, horizon: int | None = None, with_action: bool = False,
                       checkpoint=None) -> ClosedLoop:
    """The env an `Expert` was trained on (rebuilt from its metadata) under its deterministic policy.

    `horizon` defaults to the env's episode length; `checkpoint` (the path the
    expert was loaded from) adds its sha256 to the tube's metadata.
    """
    from tubedagger.envs.registry import env_spec
    from tubedagger.experts.train import expert_env

    env_name = expert.env_name
    env = expert_env(expert, episode_length=None)
    horizon = int(horizon or env_spec(env_name).episode_length)
    metadata = {"system": env_name, "obs_mask": expert.metadata.get("obs_mask")}
    if checkpoint is not None:
        metadata["expert_hash"] = checkpoint_hash(checkpoint)
    return env_closed_loop(env, expert.policy(deterministic=True), horizon=horizon, with_action=with_action,
                           env_name=env_name, metadata=metadata)


def ode_closed_loop(vector_field: Callable[[jax.Array], jax.Array], center0, *, horizon: int, dt: float,
                    name: str, rtol: float = 1e-6, atol: float = 1e-8, metadata: dict | None = None) -> ClosedLoop:
    """dx/dt = vector_field(x) (n,) -> (n,), solved by diffrax and saved at t = 0, dt, ..., (T-1) dt.

    Tsit5 with a PID step-size controller at (rtol, atol); forward-mode
    differentiable (diffrax.ForwardMode), which the Lipschitz bound needs.
    """
    import diffrax

    if horizon < 2:
        raise ValueError(f"horizon = {horizon}; an ODE system needs >= 2 steps")
    times = np.arange(horizon) * dt
    term = diffrax.ODETerm(lambda t, x, args: vector_field(x))

    def trajectory(x0):
        solution = diffrax.diffeqsolve(
            term, diffrax.Tsit5(), t0=0.0, t1=float(times[-1]), dt0=min(dt, 0.01),
            y0=x0, saveat=diffrax.SaveAt(ts=jnp.asarray(times, jnp.float32)),
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
            adjoint=diffrax.ForwardMode(), max_steps=max(4096, 64 * horizon),
            # No runtime error callback: a host callback keeps XLA from storing the compiled
            # program in the persistent cache. A failed solve gives NaN outputs instead,
            # which compute_tube reports as a clear error.
            throw=False,
        )
        return jnp.where(solution.result == diffrax.RESULTS.successful, solution.ys, jnp.nan)

    return ClosedLoop(name=name, center0=np.asarray(center0, np.float32), horizon=horizon, dt=dt,
                      trajectory=trajectory, coordinates="state", metadata=dict(metadata or {}),
                      output_size=len(center0))


def linear_closed_loop(matrix, center0, *, horizon: int, dt: float = 1.0, name: str = "linear") -> ClosedLoop:
    """x_{t+1} = M x_t with M (n, n); the slice at step t is M^t applied to the initial ball."""
    matrix = jnp.asarray(matrix, jnp.float32)

    def trajectory(x0):
        def step(x, _):
            return matrix @ x, x

        return jax.lax.scan(step, x0, None, length=horizon)[1]

    return ClosedLoop(name=name, center0=np.asarray(center0, np.float32), horizon=horizon, dt=dt,
                      trajectory=trajectory, coordinates="state",
                      output_size=len(center0))


def van_der_pol(*, duration: float = 2.0, dt: float = 0.01) -> ClosedLoop:
    """GoTube's Van der Pol benchmark: x' = y, y' = (x^2 - 1) y - x from around (-1, -1).

    `duration` seconds at `dt` gives round(duration / dt) + 1 steps.
    """
    def field(state):
        x, y = state[0], state[1]
        return jnp.stack([y, (x * x - 1.0) * y - x])

    horizon = int(round(duration / dt)) + 1
    return ode_closed_loop(field, [-1.0, -1.0], horizon=horizon, dt=dt, name="van_der_pol",
                           metadata={"system": "van_der_pol", "duration": duration})


# The pendulum of nn_pendulum: theta measured from upright, unit mass and length.
_GRAVITY, _DAMPING, _MAX_TORQUE = 9.81, 0.1, 15.0


def _fit_pendulum_controller(hidden: int = 16, seed: int = 0) -> dict[str, np.ndarray]:
    """Weights of u = MAX_TORQUE * tanh(w2 . tanh(W1 x + b1) + b2) imitating a PD law.

    W1, b1 are fixed random features (seeded); w2, b2 are the least-squares
    fit of atanh(u_pd / MAX_TORQUE) on a grid of states, so the network is
    a genuine MLP controller, reproducible without a training run.
    """
    rng = np.random.default_rng(seed)
    w1 = rng.normal(0.0, 0.7, (hidden, 2))
    b1 = rng.normal(0.0, 0.3, hidden)
    theta, omega = np.meshgrid(np.linspace(-1.5, 1.5, 41), np.linspace(-4.0, 4.0, 41))
    states = np.stack([theta.ravel(), omega.ravel()], axis=1)
    gains = np.array([-20.0, -5.0])  # stabilises theta'' = g sin(theta) + u
    target = np.arctanh(np.clip(states @ gains / _MAX_TORQUE, -0.95, 0.95))
    features = np.concatenate([np.tanh(states @ w1.T + b1), np.ones((len(states), 1))], axis=1)
    solution = np.linalg.lstsq(features, target, rcond=None)[0]
    return {"w1": w1, "b1": b1, "w2": solution[:-1], "b2": solution[-1:]}


def nn_pendulum(*, duration: float = 3.0, dt: float = 0.05, center=(0.5, 0.0)) -> ClosedLoop:
    """A torque-limited pendulum (theta from upright, omega) under a 16-unit tanh MLP controller.

    theta' = omega, omega' = g sin(theta) - 0.1 omega + u(theta, omega), with
    |u| <= 15 from the fitted network (see `_fit_pendulum_controller`).
    """
    params = {k: jnp.asarray(v, jnp.float32) for k, v in _fit_pendulum_controller().items()}

    def field(state):
        hidden = jnp.tanh(params["w1"] @ state + params["b1"])
        torque = _MAX_TORQUE * jnp.tanh(params["w2"] @ hidden + params["b2"][0])
        theta, omega = state[0], state[1]
        return jnp.stack([omega, _GRAVITY * jnp.sin(theta) - _DAMPING * omega + torque])

    horizon = int(round(duration / dt)) + 1
    return ode_closed_loop(field, list(center), horizon=horizon, dt=dt, name="nn_pendulum",
                           metadata={"system": "nn_pendulum", "duration": duration})


ODE_SYSTEMS = {"van_der_pol": van_der_pol, "nn_pendulum": nn_pendulum}
"""Built-in continuous-time systems by name: name -> factory(duration=, dt=)."""
