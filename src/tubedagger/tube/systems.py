"""Closed-loop systems a reach-tube can be built for.

A `ClosedLoop` is a deterministic map from an initial state x0 (n,) to the
trajectory of the tube's coordinates y_0..y_{T-1}, shape (T, m), plus what
the tube engine (`tube.gotube`) needs to know about its initial states:

  * which initial sets it can start from (`ClosedLoop.initial_sets`):
    "sphere" and "ball" around `center0` always, "reset" when the system has
    a reset distribution of its own (`reset_trajectory`: a rollout from the
    env's own `reset(key)` state, so a reset tube's samples are exactly the
    episode starts the loop meets);
  * whether it is a flow (`flow`): a smooth ODE (or another diffeomorphism
    of x0), the assumption under which GoTube's Lipschitz bound argues from
    the sphere alone. Env closed loops are not flows: episodes terminate
    and their state is then held, nav2d freezes at the goal, and Brax has
    contact, so the images of the sphere need not bound the images of the
    ball (measured on inverted_pendulum, BENCHMARKS-HISTORY.md).

The trajectory function must be jittable and vmappable; the Lipschitz bound
also needs dy_t/dx0 (`trajectory_and_jacobian`: forward-mode through the
trajectory by default, the variational equations for ODE systems).

Built in:
  * `env_closed_loop`: a Brax/nav2d env driven by a policy `(obs, key) ->
    action`, in discrete time at the env's dt; x0 is the physical state (q,
    qd) set through `envs.state.reset_to`, y_t the observation (or
    observation + action); reset starts roll out from the env's own `reset`.
  * `ode_closed_loop`: dx/dt = f(x) integrated with diffrax (Tsit5, adaptive
    steps), saved every dt; y_t = x(t).
  * `linear_closed_loop`: x_{t+1} = M x_t, whose tube radius is known exactly.
  * `van_der_pol` (GoTube's benchmark) and `nn_pendulum` (a pendulum under
    a small tanh-MLP controller whose weights this module fits itself).

This module knows nothing of experts or checkpoints: the experiments layer
(`tubedagger.experiments.expert_tube`) turns an expert into an env and a
policy and calls `env_closed_loop`.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

Trajectory = Callable[[jax.Array], jax.Array]
"""x0 (n,) -> y (T, m): the tube coordinates at steps 0..T-1."""
ResetTrajectory = Callable[[jax.Array, jax.Array], jax.Array]
"""(key, nominal) -> y (T, m): the rollout from the system's reset(key) state, or from center0 where the
bool () `nominal` is true; jittable and vmappable."""
WithJacobian = Callable[[jax.Array], tuple[jax.Array, jax.Array]]
"""x0 (n,) -> (y (T, m), dy/dx0 (T, m, n))."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class ClosedLoop:
    """A closed-loop system for tube construction (see the module docstring)."""

    name: str
    """Shown in summaries and stored in tube metadata."""
    center0: np.ndarray
    """(n,) float32, the centre of the sphere/ball of initial states (an env's nominal state)."""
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
    flow: bool = False
    """True for the flow of a smooth ODE (or another diffeomorphism of x0): the
    assumption of the Lipschitz bound. False for env closed loops."""
    reset_trajectory: ResetTrajectory | None = None
    """Rollouts from the system's own reset distribution (an env's reset); None: it has none."""
    jacobian: WithJacobian | None = None
    """x0 -> (y, dy/dx0) when the builder has a cheaper way than forward mode
    through `trajectory` (ODEs: the variational equations); None: jax.jacfwd."""
    compiler_options: dict | None = None
    """XLA options for this system's compiled programs (`jax.jit(compiler_options=)`); None: XLA's defaults.
    ODE systems compile without LLVM's backend optimisation (see `ode_closed_loop`)."""
    sequential: bool = False
    """Roll a batch's starts out one after another (`lax.map`) instead of vmapped (`map_starts`). ODE systems
    on a CPU do: vmapping an adaptive solve batches its while loop, which takes twice as long to trace and
    runs no faster (every start then waits for the slowest, with a select on every carry)."""
    program_id: dict | None = None
    """JSON-serialisable facts that name everything the traced functions close over (the vector field, its
    parameters, the horizon, ...): with it, `compute_tube` may keep the system's traced programs on disk
    (`tubedagger.programs.export`) under that name and this code's digest. None: never kept (env closed loops,
    whose experts and envs are not named here)."""

    def __post_init__(self):
        center = np.asarray(self.center0, np.float32)
        if center.ndim != 1 or center.shape[0] < 2:
            raise ValueError(f"center0 has shape {center.shape}; expected (n,) with n >= 2 "
                             "(a sphere of initial states needs at least 2 dimensions)")
        if not np.all(np.isfinite(center)):
            raise ValueError(f"center0 = {center.tolist()}; allowed: finite numbers")
        _check_horizon(self.horizon, 1)
        _check_positive("dt", self.dt)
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

    @property
    def initial_sets(self) -> tuple[str, ...]:
        """The initial-set kinds this system can start from (see INITIAL_SETS)."""
        return ("sphere", "ball") + (("reset",) if self.reset_trajectory is not None else ())

    @property
    def default_initial_set(self) -> str:
        """"reset" where the system has a reset distribution (the starts its users meet), else "sphere"."""
        return "reset" if self.reset_trajectory is not None else "sphere"

    def trajectory_and_jacobian(self, x0: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(y (T, m), dy/dx0 (T, m, n)) at x0 (n,)."""
        if self.jacobian is not None:
            return self.jacobian(x0)
        # has_aux returns the trajectory itself along with its Jacobian.
        jac, ys = jax.jacfwd(lambda z: (self.trajectory(z),) * 2, has_aux=True)(x0)
        return ys, jac

    def map_starts(self, fn: Callable, starts):
        """fn applied to each start: `starts` is an array (B, ...) or a tuple of them (the rows of each go to
        fn together); the outputs gain a leading axis B. vmapped, or `lax.map` for a `sequential` system (the
        same trajectories either way, to float rounding: each start's rollout does not depend on the others)."""
        if not isinstance(starts, tuple):
            starts = (starts,)
        if self.sequential:
            return jax.lax.map(lambda row: fn(*row), starts)
        return jax.vmap(fn)(*starts)

    def times(self) -> np.ndarray:
        """(T,) float32 seconds of each step."""
        return (np.arange(self.horizon) * self.dt).astype(np.float32)


MAX_STEPS = 1_000_000
"""The most steps a system's trajectory may have (a tube holds an n x n metric per step)."""


def _check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not (
            np.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r}; allowed: a finite number > 0")
    return float(value)


def _check_horizon(horizon, minimum: int, what: str = "a system") -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or not (
            minimum <= horizon <= MAX_STEPS):
        raise ValueError(f"horizon = {horizon!r}; allowed: an integer from {minimum} to {MAX_STEPS} "
                         f"({what} needs >= {minimum} steps)")
    return int(horizon)


def _steps(duration, dt) -> int:
    """Steps of `duration` seconds at `dt` (both finite and > 0): round(duration / dt) + 1, at least 2."""
    duration, dt = _check_positive("duration", duration), _check_positive("dt", dt)
    if dt > duration:
        raise ValueError(f"dt = {dt:g}; allowed: at most the duration ({duration:g} s): an ODE system needs "
                         ">= 2 steps")
    steps = int(round(duration / dt)) + 1
    if steps > MAX_STEPS:
        raise ValueError(f"duration / dt = {duration:g} / {dt:g} gives {steps} steps; allowed: at most {MAX_STEPS}")
    return steps


def start_keys(start_key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(reset key, noise key) of one reset start of `env_closed_loop`: the env's reset gets the first, the
    executed-action noise is drawn from the second, so no key the env derives is a noise key."""
    reset_key, noise_key = jax.random.split(start_key)
    return reset_key, noise_key


EVERY_SPACE = "obs+action+state"
"""`env_closed_loop`'s space whose y_t is concat(obs_t, a_t, x_t): every env tube's coordinates from one rollout
(`experiments.auto_tube` builds every candidate tube from one set of rollouts)."""


def env_rollout(env, policy, start, noise: jax.Array, *, noisy: bool, space: str = "obs",
                action_low: float = -1.0, action_high: float = 1.0) -> jax.Array:
    """y_t (T, m) of the policy's closed loop from the env state `start` for T = len(noise) steps.

    `noisy`: the executed action is the noisy expert's `envs.rollout.noisy_expert_action(a_t, noise_t)`
    (noise (T, action_size) = σ z_t), else a_t itself. y_t is the observation, the observation and a_t,
    or the physical state (`space`, see `env_closed_loop`), or all three at once (`EVERY_SPACE`: obs, a_t,
    state, concatenated); after a done the state is held (Brax physics stepped past an end can diverge).
    """
    from tubedagger.envs.rollout import noisy_expert_action, unroll
    from tubedagger.envs.state import physical_state

    key = jax.random.PRNGKey(0)  # a deterministic policy ignores it

    def act(carry, state, alive, w):
        action = policy(state.obs, key)
        if space == "state":
            y = physical_state(env, state)
        elif space == EVERY_SPACE:
            y = jnp.concatenate([state.obs, action, physical_state(env, state)])
        else:
            y = jnp.concatenate([state.obs, action]) if space == "obs+action" else state.obs
        executed = noisy_expert_action(action, w, low=action_low, high=action_high) if noisy else action
        return carry, executed, y

    return unroll(env, start, act, noise, hold=True)[1].extra


def env_closed_loop(env, policy, *, horizon: int, with_action: bool = False, name: str | None = None,
                    env_name: str | None = None, metadata: dict | None = None, action_noise: float = 0.0,
                    action_low: float = -1.0, action_high: float = 1.0, space: str | None = None,
                    program_id: dict | None = None) -> ClosedLoop:
    """An env under a deterministic policy `(obs, key) -> action` for `horizon` steps.

    x0 is the physical state (q, qd) of `envs.state`; the centre is the env's
    nominal initial state. Reset starts (`reset_trajectory`) roll out from
    the env's own `reset(key)` state, not from its physical state set again
    through `reset_to` (which normalises free-joint quaternions that Brax's
    reset noise leaves unnormalised: 0.03 apart in ant's observation).
    y_t = obs_t (obs_size,), or concat(obs_t, a_t) (obs_size + action_size,)
    with `with_action`, where a_t = policy(obs_t), or the physical state x_t = (q_t, qd_t) (n,) with
    `space` "state" (`envs.state.physical_state`: root position included, which ant's and halfcheetah's
    observations leave out). `space` ("obs", "obs+action", "state") overrides `with_action`.
    After an early termination (the ant falls, nav2d
    crashes) the state is held: the episode is over, and Brax physics
    stepped past it can diverge to NaN (seen with ant), which would poison
    the slice's metric. The trajectory keeps its shape (T, m) and repeats
    the last state's output.

    `action_noise` σ > 0 executes clip(a_t + σ z_t, action_low, action_high)
    with z_t ~ N(0, I) drawn from a key split off the start's key, apart from the
    key the env's reset gets (reset starts only; the
    nominal centre trajectory stays noise-free): the closed loop of the
    interactive loop's supervisor mode, which executes the expert's action
    with noise σ. y_t keeps the policy's own action a_t.

    `program_id` (`ClosedLoop.program_id`) names the env and the policy (e.g. the env's name and the
    expert checkpoint's sha256) for a caller that can; the horizon, the space, the noise and the action
    bounds are added here. None (the default): the tube's programs are never kept on disk.
    """
    from tubedagger.envs.registry import env_dt
    from tubedagger.envs.state import nominal_state, reset_to
    from tubedagger.tube.tube import ENV_COORDINATES

    space = space or ("obs+action" if with_action else "obs")
    if space not in ENV_COORDINATES and space != EVERY_SPACE:
        raise ValueError(f"space = {space!r}; allowed: {', '.join(ENV_COORDINATES)}, {EVERY_SPACE}")
    if not (isinstance(action_noise, (int, float)) and not isinstance(action_noise, bool)
            and np.isfinite(action_noise) and action_noise >= 0):
        raise ValueError(f"action_noise = {action_noise!r}; allowed: a finite number >= 0")
    key = jax.random.PRNGKey(0)  # a deterministic policy ignores it

    def rollout(start, noise_key=key, noisy=False):
        noise = action_noise * jax.random.normal(noise_key, (horizon, int(env.action_size)))
        return env_rollout(env, policy, start, jnp.where(noisy, noise, 0.0), noisy=action_noise > 0, space=space,
                           action_low=action_low, action_high=action_high)

    def trajectory(x0):
        return rollout(reset_to(env, x0))

    center0 = np.asarray(nominal_state(env))

    def reset_trajectory(start_key, nominal):
        # Split, so the env never sees the key the noise is drawn from: a key derived from the env's own
        # reset key (fold_in(reset_key, 1)) is, under JAX's partitionable threefry, the very
        # split(reset_key, 3)[1] that Brax's inverted_pendulum reset draws its offsets from (the first
        # noise draws then correlated 0.978 with the start).
        reset_key, noise_key = start_keys(start_key)
        # One rollout program for both starts: the state is chosen before the scan.
        drawn, fixed = env.reset(reset_key), reset_to(env, jnp.asarray(center0), reset_key)
        start = jax.tree_util.tree_map(lambda a, b: jnp.where(nominal, a, b), fixed, drawn)
        return rollout(start, noise_key, ~jnp.asarray(nominal))

    coordinates = ENV_COORDINATES.get(space, space)
    if program_id is not None:
        program_id = {**program_id, "horizon": horizon, "space": space, "action_noise": float(action_noise),
                      "action_bounds": [float(action_low), float(action_high)]}
    return ClosedLoop(name=name or env_name or type(env).__name__, center0=center0,
                      horizon=horizon, dt=env_dt(env), trajectory=trajectory, coordinates=coordinates,
                      env=env_name, metadata={**(metadata or {}), "action_noise": float(action_noise)},
                      reset_trajectory=reset_trajectory, program_id=program_id)


def ode_closed_loop(vector_field: Callable[[jax.Array], jax.Array], center0, *, horizon: int, dt: float,
                    name: str, rtol: float = 1e-6, atol: float = 1e-8, metadata: dict | None = None,
                    sequential: bool | None = None, field_id: dict | None = None) -> ClosedLoop:
    """dx/dt = vector_field(x) (n,) -> (n,), solved by diffrax and saved at t = 0, dt, ..., (T-1) dt.

    Tsit5 with a PID step-size controller at (rtol, atol). `sequential`
    (`ClosedLoop.sequential`; None: on a CPU, not on an accelerator) solves
    a batch's starts one after another: on a CPU this traces in half the
    time of the vmapped solve and runs no slower (Van der Pol, BENCHMARKS-HISTORY.md).
    The solve is forward only (`diffrax.ForwardMode`: plain while loops,
    less to trace than the checkpointed loop that reverse mode needs; the
    same steps bit for bit). The Jacobian
    dx(t)/dx0 comes from the variational equations dJ/dt = Df(x) J, J(0) =
    I, solved alongside x in one diffrax solve (`ClosedLoop.jacobian`): the
    same derivative as forward mode through the solver (to the solver's
    tolerance), at a fraction of its tracing and compile time (forward mode
    through diffrax's adaptive loop traced and compiled for ~8 s on Van der
    Pol, the variational solve for ~2 s; BENCHMARKS-HISTORY.md).

    `field_id` (JSON-serialisable) names the vector field and everything it closes over; with it the
    system gets a `ClosedLoop.program_id` and its tube programs may be kept on disk. Leave it None for a
    field whose code or parameters it cannot name.
    """
    _check_horizon(horizon, 2, what="an ODE system")
    _check_positive("dt", dt)
    times = np.arange(horizon) * dt

    def solve(field, y0):
        # Imported while tracing: a run whose programs are read back from disk (`tubedagger.programs.export`)
        # never traces, and then never pays diffrax's import (~0.4 s).
        import diffrax
        import optimistix

        # The step-size controller judges x alone (the first leaf): the variational solve then
        # takes the very steps of the plain solve, so both give the same trajectory. (Controlling
        # the error of J too changes the steps, and over 40 s of Van der Pol the phase drifts apart
        # far enough to put the plain solve's trajectories outside a tube built from the other.)
        n = len(center0)
        controller = diffrax.PIDController(rtol=rtol, atol=atol, norm=lambda y: optimistix.rms_norm(y[:n]))
        solution = diffrax.diffeqsolve(
            diffrax.ODETerm(field), diffrax.Tsit5(), t0=0.0, t1=float(times[-1]), dt0=min(dt, 0.01),
            y0=y0, saveat=diffrax.SaveAt(ts=jnp.asarray(times, jnp.float32)), stepsize_controller=controller,
            max_steps=max(4096, 64 * horizon), adjoint=diffrax.ForwardMode(),
            # No runtime error callback: a host callback keeps XLA from storing the compiled
            # program in the persistent cache. A failed solve gives NaN outputs instead,
            # which compute_tube reports as a clear error.
            throw=False,
        )
        ok = solution.result == diffrax.RESULTS.successful
        return jnp.where(ok, solution.ys, jnp.nan)

    def trajectory(x0):
        return solve(lambda t, x, args: vector_field(x), x0)

    def variational(t, state, args):
        # x and J in one flat vector [x, vec(J)] (n + n^2,): one leaf for the solver to trace, not two.
        n = len(center0)
        x, jac = state[:n], state[n:].reshape(n, n)
        return jnp.concatenate([vector_field(x), (jax.jacfwd(vector_field)(x) @ jac).reshape(-1)])

    def with_jacobian(x0):
        n = x0.shape[0]
        ys = solve(variational, jnp.concatenate([x0, jnp.eye(n, dtype=x0.dtype).reshape(-1)]))
        return ys[:, :n], ys[:, n:].reshape(-1, n, n)

    sequential = jax.default_backend() == "cpu" if sequential is None else bool(sequential)
    program_id = None if field_id is None else {
        "field": field_id, "center0": np.asarray(center0, np.float32).tolist(), "horizon": horizon, "dt": dt,
        "rtol": rtol, "atol": atol, "sequential": sequential}
    return ClosedLoop(name=name, center0=np.asarray(center0, np.float32), horizon=horizon, dt=dt,
                      trajectory=trajectory, coordinates="state", metadata=dict(metadata or {}),
                      output_size=len(center0), flow=True, jacobian=with_jacobian,
                      compiler_options=dict(FAST_COMPILE), sequential=sequential, program_id=program_id)


FAST_COMPILE = {"xla_backend_optimization_level": 0}
"""XLA options for programs that compile for longer than they run. An adaptive diffrax solve of a small ODE
runs in ~0.03 s per batch but takes longer than that to compile on a CPU; without LLVM's backend optimisation
the whole `compute_tube` takes 0.93 of the time (0.78 when its starts were vmapped; `python
bench/bench_tube.py --cases vdp2-options`, BENCHMARKS-HISTORY.md).
The results are equal to float32 rounding, not bit for bit (other instruction orders)."""


def linear_closed_loop(matrix, center0, *, horizon: int, dt: float = 1.0, name: str = "linear") -> ClosedLoop:
    """x_{t+1} = M x_t with M (n, n); the slice at step t is M^t applied to the initial ball.

    Counts as a flow for the Lipschitz bound: a distance |A (M^t x - M^t c0)| is convex in x, so its
    largest value over the ball lies on the sphere, for any M.
    """
    matrix = jnp.asarray(matrix, jnp.float32)

    def trajectory(x0):
        def step(x, _):
            return matrix @ x, x

        return jax.lax.scan(step, x0, None, length=horizon)[1]

    return ClosedLoop(name=name, center0=np.asarray(center0, np.float32), horizon=horizon, dt=dt,
                      trajectory=trajectory, coordinates="state", output_size=len(center0), flow=True)


def van_der_pol(*, duration: float = 2.0, dt: float = 0.01) -> ClosedLoop:
    """GoTube's Van der Pol benchmark: x' = y, y' = (x^2 - 1) y - x from around (-1, -1).

    `duration` seconds at `dt` gives round(duration / dt) + 1 steps.
    """
    def field(state):
        x, y = state[0], state[1]
        return jnp.stack([y, (x * x - 1.0) * y - x])

    horizon = _steps(duration, dt)
    return ode_closed_loop(field, [-1.0, -1.0], horizon=horizon, dt=dt, name="van_der_pol",
                           metadata={"system": "van_der_pol", "duration": duration},
                           field_id={"system": "van_der_pol"})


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

    horizon = _steps(duration, dt)
    weights = hashlib.sha256(b"".join(np.asarray(v, np.float32).tobytes() for v in params.values())).hexdigest()
    return ode_closed_loop(field, list(center), horizon=horizon, dt=dt, name="nn_pendulum",
                           metadata={"system": "nn_pendulum", "duration": duration},
                           field_id={"system": "nn_pendulum", "weights": weights[:16]})


ODE_SYSTEMS = {"van_der_pol": van_der_pol, "nn_pendulum": nn_pendulum}
"""Built-in continuous-time systems by name: name -> factory(duration=, dt=)."""
