"""Environment names, their static facts (sizes, dt, solved rewards), `make_env`, and `register_env`.

Each env is one `EnvSpec`: its facts and a factory that builds it. The
sizes and dt of the built-in specs are facts of the env as built by
`make_env(name)` (full observation, the default backend), written down so
that listing them (`tubedagger envs`) builds nothing; `derived_facts`
measures them from the built env, and `tests/envs/test_registry.py` checks
that both agree. A user's env is one call, which derives its facts:

    register_env("cart1d", Cart1D, solved_reward=-50.0, episode_length=100)
    make_env("cart1d")                      # sweeps, tubes, experts and the CLI take the name from here on

The env is any Brax-API `Env`: a Brax `PipelineEnv` works as it is, any
other implements `envs.protocol.PhysicalEnv`. For the command line (and for
the processes a sweep may start), a package names a function that
registers its envs as an entry point of the group `tubedagger.envs`; the
registry calls every such function the first time it meets a name it does
not know.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import sys
from typing import Callable

from brax.envs.base import Env
from brax.envs.wrappers.training import EpisodeWrapper

from tubedagger.envs.masks import ObservationMask, validate_mask
from tubedagger.envs.state import observation_size, state_size

DEFAULT_BACKEND = "generalized"
"""Brax backend of the paper's experts."""
BRAX_BACKENDS = (DEFAULT_BACKEND, "positional", "spring", "mjx")
"""The physics backends of a Brax task, its default first."""
PLUGIN_GROUP = "tubedagger.envs"
"""Entry-point group of functions that register a package's envs (called with no arguments)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnvSpec:
    """What the project knows about an environment besides its dynamics, and how to build it."""

    name: str
    solved_reward: float
    """Evaluation return at which a novice counts as having solved the task."""
    solved_source: str
    """Where the solved threshold comes from (a key of `SOLVED_SOURCES`)."""
    episode_length: int
    """Default episode length in steps."""
    obs_size: int
    """Length of the full observation (no mask)."""
    action_size: int
    """Length of the action."""
    state_size: int
    """Length of the physical state (q, qd) that tubes start from."""
    dt: float
    """Control time step in seconds (Brax: sys.opt.timestep * n_frames)."""
    factory: Callable[..., Env]
    """factory(**kwargs) -> the bare env; with `backend=` as well where `backends` is not empty."""
    env_class: str
    """"module:Class" of the env the factory builds: how `env_name_of` names a built env (imported only then)."""
    backends: tuple[str, ...] = ()
    """Physics backends the factory takes (`backend=`), the default first; () for an env with its own dynamics."""
    picture: str | None = None
    """'module:attr' of the env's `envs.picture.EnvPicture` (a callable returning one), imported on use: how
    its figures draw it from above (nav2d's arena); None: no such picture."""
    obs_names: tuple[str, ...] | None = None
    """Physical names of the observation's entries (the axes of tube figures); None: not named (an env with a
    picture names them there; the physical state is named from the MuJoCo model, `envs.names`)."""
    ppo_preset: dict | None = None
    """PPO hyperparameters published with the env (`experts.presets.PPOPreset` fields, with their `source`), the
    preset `train_expert` uses for it; None: the project's own or the generic preset."""

    def backend(self, backend: str | None) -> str | None:
        """The backend a build of this env uses (None: its own dynamics); ValueError naming the allowed ones."""
        if not self.backends:
            if backend not in (None, self.name):
                raise ValueError(f"{self.name} has its own dynamics; backend must be None or {self.name!r}, "
                                 f"got {backend!r}")
            return None
        if backend is None:
            return self.backends[0]
        if backend not in self.backends:
            raise ValueError(f"unknown backend {backend!r} for {self.name}; allowed: {', '.join(self.backends)}")
        return backend

    def build(self, backend: str | None = None, **kwargs) -> Env:
        """The bare env (no wrapper) on `backend` (default: the spec's first)."""
        backend = self.backend(backend)
        return self.factory(**kwargs) if backend is None else self.factory(backend=backend, **kwargs)


SOLVED_SOURCES = {
    "paper": "the paper's appendix table of solved thresholds",
    "expert80": "our choice: 80% of the return of the paper authors' published expert",
    "expert/0.8": "our choice: the paper authors' expert return / 0.8 (the returns are negative)",
    "goal": "our choice: only reachable by reaching the goal (bonus 100 + route progress)",
    "provisional": "our choice, provisional: no paper threshold and no published expert",
    "user": "set by whoever registered the env (`tubedagger.envs.register_env`)",
}
_PAPER, _ANCHOR, _ANCHOR_NEG = "paper", "expert80", "expert/0.8"


def _nav2d(**kwargs) -> Env:
    from tubedagger.envs.nav2d import Nav2D

    return Nav2D(**kwargs)


def _brax_task(name: str) -> Callable[..., Env]:
    def factory(*, backend: str, **kwargs) -> Env:
        from brax import envs as brax_envs

        return brax_envs.get_environment(name, backend=backend, **kwargs)

    return factory


def _brax_spec(name: str, env_class: str, **facts) -> EnvSpec:
    return EnvSpec(name=name, episode_length=1000, factory=_brax_task(name), env_class=env_class,
                   backends=BRAX_BACKENDS, **facts)


ENV_SPECS: dict[str, EnvSpec] = {
    s.name: s
    for s in [
        EnvSpec(name="nav2d", solved_reward=150.0, episode_length=200, solved_source="goal",
                obs_size=4, action_size=2, state_size=4, dt=0.05, factory=_nav2d,
                env_class="tubedagger.envs.nav2d:Nav2D", picture="tubedagger.envs.nav2d_plot:picture"),
        _brax_spec("inverted_pendulum", "brax.envs.inverted_pendulum:InvertedPendulum", solved_reward=1000.0,
                   solved_source=_PAPER, obs_size=4, action_size=1, state_size=4, dt=0.04,
                   obs_names=("cart position", "pole angle", "cart velocity", "pole angular velocity")),
        _brax_spec("inverted_double_pendulum", "brax.envs.inverted_double_pendulum:InvertedDoublePendulum",
                   solved_reward=5000.0, solved_source=_PAPER, obs_size=8, action_size=1, state_size=6, dt=0.02,
                   obs_names=("cart position", "sin pole 1 angle", "sin pole 2 angle", "cos pole 1 angle",
                              "cos pole 2 angle", "cart velocity", "pole 1 angular velocity",
                              "pole 2 angular velocity")),
        _brax_spec("hopper", "brax.envs.hopper:Hopper", solved_reward=2500.0, solved_source=_PAPER,
                   obs_size=11, action_size=3, state_size=12, dt=0.008),
        _brax_spec("halfcheetah", "brax.envs.half_cheetah:Halfcheetah", solved_reward=8000.0, solved_source=_PAPER,
                   obs_size=17, action_size=6, state_size=18, dt=0.05),
        _brax_spec("ant", "brax.envs.ant:Ant", solved_reward=7000.0, solved_source=_PAPER,
                   obs_size=27, action_size=8, state_size=29, dt=0.05),
        _brax_spec("humanoid", "brax.envs.humanoid:Humanoid", solved_reward=7750.0, solved_source=_ANCHOR,
                   obs_size=244, action_size=17, state_size=47, dt=0.015),
        _brax_spec("humanoidstandup", "brax.envs.humanoidstandup:HumanoidStandup", solved_reward=39500.0,
                   solved_source=_ANCHOR, obs_size=244, action_size=17, state_size=47, dt=0.015),
        _brax_spec("pusher", "brax.envs.pusher:Pusher", solved_reward=-340.0, solved_source=_ANCHOR_NEG,
                   obs_size=23, action_size=7, state_size=22, dt=0.05),
        _brax_spec("reacher", "brax.envs.reacher:Reacher", solved_reward=-11.4, solved_source=_ANCHOR_NEG,
                   obs_size=11, action_size=2, state_size=8, dt=0.02),
        _brax_spec("walker2d", "brax.envs.walker2d:Walker2d", solved_reward=3000.0, solved_source="provisional",
                   obs_size=17, action_size=6, state_size=18, dt=0.008),
    ]
}
"""Every registered env by name: the built-in ones, then those `register_env` added."""
ENV_NAMES: tuple[str, ...] = tuple(ENV_SPECS)
"""The built-in envs' names (`registered_names()` adds the users')."""
_plugins_loaded = False


def load_plugin_envs() -> None:
    """Call every function of the entry-point group `tubedagger.envs` (once per process)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    from importlib.metadata import entry_points

    for point in entry_points(group=PLUGIN_GROUP):
        try:
            point.load()()
        except Exception as error:  # a broken plugin names itself; the built-in envs still work
            raise ValueError(f"entry point {point.name} = {point.value} of group {PLUGIN_GROUP!r} failed: "
                             f"{type(error).__name__}: {error}") from error


def registered_names() -> tuple[str, ...]:
    """The names of every registered env, the plugins' included."""
    load_plugin_envs()
    return tuple(ENV_SPECS)


def env_spec(name: str) -> EnvSpec:
    """The spec of `name`; unknown names raise a ValueError listing the valid ones."""
    if name not in ENV_SPECS:
        load_plugin_envs()
    if name not in ENV_SPECS:
        raise ValueError(f"unknown environment {name!r}; valid names: {', '.join(ENV_SPECS)} (or register one: "
                         "tubedagger.envs.register_env)")
    return ENV_SPECS[name]


def derived_facts(env: Env) -> dict:
    """{obs_size, action_size, state_size, dt} measured on a built env (shapes traced, nothing stepped)."""
    return {"obs_size": observation_size(env), "action_size": int(env.action_size), "state_size": state_size(env),
            "dt": env_dt(env)}


def register_env(name: str, factory: Callable[..., Env], *, solved_reward: float, episode_length: int,
                 solved_source: str = "user", backends: tuple[str, ...] = (), replace: bool = False,
                 ppo_preset: dict | None = None, picture: str | None = None) -> EnvSpec:
    """Register an env under `name` and return its spec; its sizes and dt are measured on `factory()`.

    `factory(**kwargs)` builds the bare env (with `backend=` too when
    `backends` names any); the env implements `envs.protocol.PhysicalEnv`
    or is a Brax `PipelineEnv`. ValueError naming the bad argument: a name
    taken (a built-in always, a registered one unless `replace`), a non-finite
    solved reward, an episode length < 1, an unknown solved source, an env
    without a physical state, a `ppo_preset` that is no dict (its fields are checked where a preset is made).
    `picture`: 'module:attr' of the env's `envs.picture.EnvPicture` factory, for its top-down figures.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"env name {name!r}; allowed: a Python identifier such as 'cart1d'")
    if name in ENV_NAMES or (name in ENV_SPECS and not replace):
        raise ValueError(f"env name {name!r} is taken ({'built in' if name in ENV_NAMES else 'registered'}); "
                         "allowed: a new name" + ("" if name in ENV_NAMES else ", or replace=True"))
    if isinstance(solved_reward, bool) or not isinstance(solved_reward, (int, float)) or not math.isfinite(solved_reward):
        raise ValueError(f"solved_reward {solved_reward!r}; allowed: a finite number")
    if isinstance(episode_length, bool) or not isinstance(episode_length, int) or episode_length < 1:
        raise ValueError(f"episode_length {episode_length!r}; allowed: an integer >= 1")
    if solved_source not in SOLVED_SOURCES:
        raise ValueError(f"solved_source {solved_source!r}; allowed: {', '.join(SOLVED_SOURCES)}")
    if ppo_preset is not None and not isinstance(ppo_preset, dict):
        raise ValueError(f"ppo_preset {ppo_preset!r}; allowed: a dict of PPOPreset fields (checked by "
                         "experts.presets.preset_for), or None")
    draft = EnvSpec(name=name, solved_reward=float(solved_reward), solved_source=solved_source,
                    episode_length=episode_length, obs_size=0, action_size=0, state_size=0, dt=0.0,
                    factory=factory, env_class="", backends=tuple(backends),
                    ppo_preset=None if ppo_preset is None else dict(ppo_preset), picture=picture)
    env = draft.build()
    try:
        facts = derived_facts(env)
    except TypeError as error:  # no physical state: envs.protocol names the five methods
        raise ValueError(f"env {name!r}: {error}") from None
    base = type(env.unwrapped)
    spec = dataclasses.replace(draft, env_class=f"{base.__module__}:{base.__qualname__}", **facts)
    ENV_SPECS[name] = spec
    return spec


def make_env(
    name: str,
    *,
    backend: str | None = None,
    episode_length: int | None = -1,
    obs_mask: str | None = None,
    **kwargs,
) -> Env:
    """Build an environment with Brax's `Env` API.

    Args:
      name: a registered env (`ENV_NAMES`, or one `register_env` added).
      backend: Brax physics backend; default the spec's first (`generalized`
        for the Brax tasks: the paper's experts were trained on it). An env
        with its own dynamics (nav2d) accepts only None or its own name.
      episode_length: wrap in Brax's `EpisodeWrapper` (no auto-reset) with this
        many steps; -1 takes the env's default (1000 for the Brax tasks as in
        the paper, 200 for nav2d); None returns the bare env, e.g. for
        `brax.training.agents.ppo.train`, which adds its own wrappers.
      obs_mask: observation mask (see `tubedagger.envs.masks`); None keeps
        the full observation.
      kwargs: passed to the environment's constructor.
    """
    spec = env_spec(name)
    env = spec.build(backend, **kwargs)
    if obs_mask is not None:
        validate_mask(obs_mask, env)
        env = ObservationMask(env, obs_mask)
    if episode_length == -1:
        episode_length = spec.episode_length
    if episode_length is not None:
        if not (isinstance(episode_length, int) and episode_length > 0):
            raise ValueError(f"episode_length must be a positive int, -1 or None; got {episode_length!r}")
        env = EpisodeWrapper(env, episode_length=episode_length, action_repeat=1)
    return env


def _env_class(spec: EnvSpec) -> type | None:
    module, _, qualname = spec.env_class.partition(":")
    target = sys.modules.get(module) or importlib.import_module(module)
    for part in qualname.split("."):
        target = getattr(target, part, None)
    return target if isinstance(target, type) else None


def env_name_of(env: Env) -> str | None:
    """The registry name of an env's innermost class, or None if no spec builds that class.

    An adapter class that serves several registered envs (`envs.playground.PlaygroundEnv`) says its own
    name in a `registry_name` attribute instead."""
    own = getattr(env.unwrapped, "registry_name", None)
    if own in ENV_SPECS:
        return own
    base = type(env.unwrapped)
    for name, spec in ENV_SPECS.items():
        if spec.env_class.rpartition(":")[2].rpartition(".")[2] == base.__name__ and _env_class(spec) is base:
            return name
    return None


def env_dt(env: Env) -> float:
    """Control time step of an env in seconds (Brax: sys.opt.timestep * n_frames)."""
    return float(env.unwrapped.dt)


def env_picture(name: str | None):
    """The env's `envs.picture.EnvPicture` (its `EnvSpec.picture`, imported now), or None: an unknown name, or
    an env without one."""
    spec = ENV_SPECS.get(name) if isinstance(name, str) else None
    if spec is None or spec.picture is None:
        return None
    import importlib

    module, _, attr = spec.picture.partition(":")
    return getattr(importlib.import_module(module), attr)()


def is_solved(name: str, reward: float) -> bool:
    """Whether an evaluation return reaches the env's solved threshold."""
    return not math.isnan(reward) and reward >= env_spec(name).solved_reward
