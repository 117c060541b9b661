"""Any JAX policy as the compiled loop's expert: an analytic law, an MPC solve in JAX, another library's network.

    from tubedagger.experts import PolicyExpert

    def pd_pendulum(obs, key):                       # (obs (4,), key) -> action (1,) in [-1, 1]
        return jnp.clip(jnp.array([2.0 * obs[1] + 0.5 * obs[3]]), -1.0, 1.0)

    EXPERT = PolicyExpert(act=pd_pendulum, env_name="inverted_pendulum", obs_size=4, action_size=1,
                          identity="pd-pendulum v1")

Then `expert = "mymodule:EXPERT"` in a sweep file (or `--expert mymodule:EXPERT`, or a factory
`mymodule:make_expert` that takes the built env and returns one) makes it the expert of sweeps, tubes and
the demo's machinery, exactly where a checkpoint would be.

The protocol is what the compiled paths read of an expert, and what our PPO checkpoints
(`experts.checkpoint.Expert`) also have: `policy(deterministic)` -> a jittable `(obs, key) -> action` in the
loop's [-1, 1] units; `obs_size`, `action_size`; `env_name` and `metadata` (the env it acts in: "env", and
optionally "backend", "obs_mask"); `normalizer` (observation statistics with `mean` and `std`, or None:
then `obs_normalizer = "expert"` is refused); `check_env(env)`. An expert named `module:attr` is identified
by `identity` (a name and version the user gives) and the module's source: a stored tube or kept program
of the expert is reused only while both are the same (`expert_digest`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import inspect
from typing import Any, Callable, NamedTuple

import jax.numpy as jnp

Act = Callable[[Any, Any], Any]
"""act(obs (obs_size,), key) -> action (action_size,) in [-1, 1]: jittable."""


class Statistics(NamedTuple):
    """Observation statistics an expert acts on (what `obs_normalizer = "expert"` gives the novice too)."""

    mean: Any
    std: Any


@dataclasses.dataclass(frozen=True, kw_only=True)
class PolicyExpert:
    """A jittable policy with what the compiled loop needs to know of it (see the module docstring)."""

    act: Act
    env_name: str
    obs_size: int
    action_size: int
    identity: str
    """A stable name of this policy and its version ("pd-pendulum v1"): change it when the policy changes."""
    obs_stats: tuple | None = None
    """(mean, std) (obs_size,) each, or None: the policy has no observation statistics."""
    backend: str | None = None
    """The physics backend of the env it acts in (None: the env's default)."""

    def __post_init__(self):
        for name in ("obs_size", "action_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"PolicyExpert.{name} = {value!r}; allowed: an int >= 1")
        if not callable(self.act):
            raise ValueError(f"PolicyExpert.act = {self.act!r}; allowed: a jittable function (obs, key) -> action")
        if not isinstance(self.identity, str) or not self.identity.strip():
            raise ValueError(f"PolicyExpert.identity = {self.identity!r}; allowed: a non-empty name and version "
                             "of the policy (what tells a stored tube of it from one of another policy)")
        if not isinstance(self.env_name, str) or not self.env_name:
            raise ValueError(f"PolicyExpert.env_name = {self.env_name!r}; allowed: a registered env's name")
        if self.obs_stats is not None:
            mean, std = (jnp.asarray(x, jnp.float32) for x in self.obs_stats)
            if mean.shape != (self.obs_size,) or std.shape != (self.obs_size,):
                raise ValueError(f"PolicyExpert.obs_stats have shapes {mean.shape}, {std.shape}; allowed: "
                                 f"({self.obs_size},) each")

    @property
    def metadata(self) -> dict:
        return {"env": self.env_name, "backend": self.backend, "obs_mask": None, "identity": self.identity}

    @property
    def normalizer(self) -> Statistics | None:
        return None if self.obs_stats is None else Statistics(*(jnp.asarray(x, jnp.float32) for x in self.obs_stats))

    def policy(self, deterministic: bool = True) -> Act:
        """The policy, clipped to the loop's [-1, 1] (a deterministic law either way)."""
        act = self.act
        return lambda obs, key: jnp.clip(jnp.asarray(act(obs, key), jnp.float32), -1.0, 1.0)

    def check_env(self, env) -> None:
        """ValueError unless the env's observation and action sizes are this policy's."""
        from tubedagger.envs.state import observation_size

        sizes = (observation_size(env), int(env.action_size))
        if sizes != (self.obs_size, self.action_size):
            raise ValueError(f"expert {self.identity!r} has obs_size {self.obs_size} and action_size "
                             f"{self.action_size}, but the env has obs_size {sizes[0]} and action_size {sizes[1]}; "
                             "allowed: a policy of this env's sizes")


def is_policy_name(expert) -> bool:
    """Whether an expert argument names a policy ('module:attr') rather than a checkpoint path."""
    text = str(expert)
    module, _, attr = text.partition(":")
    return bool(attr) and attr.isidentifier() and all(part.isidentifier() for part in module.split("."))


def load_policy_expert(name: str, env_name: str) -> PolicyExpert:
    """The `PolicyExpert` 'module:attr' names: the object itself, or a factory called with the built env.

    ValueError naming what is wrong: an import that fails, an attribute that is neither, a policy of another
    env or of other sizes.
    """
    from tubedagger.envs.registry import make_env

    module_name, _, attr = name.partition(":")
    try:
        found = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"expert {name!r} cannot be imported ({error}); allowed: a checkpoint path or an "
                         "importable 'module:attr' naming a PolicyExpert or a factory env -> PolicyExpert") from None
    if not isinstance(found, PolicyExpert):
        if not callable(found):
            raise ValueError(f"expert {name!r} is of type {type(found).__name__!r}; allowed: a PolicyExpert or a "
                             "factory env -> PolicyExpert")
        env = make_env(env_name)
        found = found(env)
        if not isinstance(found, PolicyExpert):
            raise ValueError(f"expert factory {name!r} returned a {type(found).__name__}; allowed: a PolicyExpert")
    if found.env_name != env_name:
        raise ValueError(f"expert {name!r} is for env {found.env_name!r}, not {env_name!r}")
    env = make_env(env_name, backend=found.backend)
    found.check_env(env)
    check_answers(name, found, env)
    return found


PROBE_RESETS = 8
"""Reset states `check_answers` asks a policy at, before any compiled program runs it."""

BOUND_SLACK = 1e-5
"""How far outside [-1, 1] an answer may be: float32 round-off of a policy that clips."""


def check_answers(name: str, expert: PolicyExpert, env) -> None:
    """The host driver's checks of an expert's answers, made once at load: at `PROBE_RESETS` reset states the
    policy (unclipped) must trace under `jax.jit` and return a finite action of shape (action_size,) in [-1, 1].

    A compiled loop cannot check each answer as the host driver does, and `policy()` clips, so an action in the
    env's own units (±3, say) would otherwise be clipped silently at every step. ValueError naming the first
    bad answer and what is allowed.
    """
    import jax
    import numpy as np

    keys = jax.random.split(jax.random.PRNGKey(0), PROBE_RESETS)
    try:
        obs = jax.jit(jax.vmap(lambda key: env.reset(key).obs))(keys)
        answers = np.asarray(jax.jit(jax.vmap(expert.act))(obs, keys))
    except Exception as error:  # a policy that does not trace: its own error, named
        raise ValueError(f"expert {name!r} cannot be run under jax.jit and jax.vmap ({type(error).__name__}: "
                         f"{error}); allowed: a jittable (obs, key) -> action in jax.numpy") from None
    where = f"at the reset state of env {expert.env_name!r}"
    if answers.shape != (PROBE_RESETS, expert.action_size):
        raise ValueError(f"expert {name!r} returned an action of shape {answers.shape[1:]} {where}; allowed: "
                         f"shape ({expert.action_size},)")
    for row, action in enumerate(answers):
        if not np.all(np.isfinite(action)):
            raise ValueError(f"expert {name!r} returned a non-finite action {action.tolist()} {where} "
                             f"(reset {row}); allowed: finite values in [-1, 1]")
        outside = np.flatnonzero(np.abs(action) > 1.0 + BOUND_SLACK)
        if outside.size:
            i = int(outside[0])
            raise ValueError(f"expert {name!r} returned action[{i}] = {action[i]:g} {where} (reset {row}), outside "
                             "the loop's [-1, 1] action units; allowed: actions in [-1, 1] (scale from the env's "
                             "bounds and clip in the policy)")


def expert_digest(name: str, expert: PolicyExpert) -> str:
    """sha256 of what identifies a policy expert: its name, its `identity` and its module's source."""
    module = importlib.import_module(name.partition(":")[0])
    try:
        source = inspect.getsource(module)
    except (OSError, TypeError):  # a module without a source file: its identity alone
        source = ""
    digest = hashlib.sha256()
    for part in (name, expert.identity, expert.env_name, str(expert.obs_size), str(expert.action_size), source):
        digest.update(part.encode() + b"\0")
    return digest.hexdigest()
