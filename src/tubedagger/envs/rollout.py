"""One episode primitive, `unroll`, and the rollouts built on it, for any `(obs, key) -> action` policy.

    final, steps = unroll(env, env.reset(key), act, xs)      # act(carry, env_state, alive, x) -> ...
    steps.obs, steps.action, steps.reward, steps.alive        # (T, ...) each; steps.extra: what `act` records

An episode is a `lax.scan` of T steps over a step function the caller
composes (who acts, what is recorded); `unroll` steps the env, keeps the
done rule (alive until the first `done`, rewards after it masked) and, on
request, classifies failures through the env protocol and holds the state
after an end. Every episode of the package goes through it: the loop's
collection and evaluation episodes, the demonstrations, the tube's
rollouts, the tube diagnosis, the gate-quality check and `play`. Episodes
have a fixed number of steps so that they jit and vmap.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from jax.flatten_util import ravel_pytree

from tubedagger.envs.protocol import failure

Policy = Callable[[jax.Array, jax.Array], jax.Array]
"""One call shape for every policy: (obs (obs_size,), key) -> action (act_size,)."""

Act = Callable[[Any, State, jax.Array, Any], tuple[Any, jax.Array, Any]]
"""act(carry, env_state, alive (), x) -> (carry, action (act_size,), extra): one step's choice of action from
the env state before it and what the caller records of it (any pytree, or None). `alive` is 1.0 while the
episode runs; `x` is this step's slice of `unroll`'s inputs."""


class Step(NamedTuple):
    """What `unroll` records of every step; each field with a leading (T,) axis after the scan."""

    obs: jax.Array
    """(obs_size,) the observation before the action."""
    action: jax.Array
    """(act_size,) the action executed."""
    reward: jax.Array
    """() the step's reward, 0 once the episode has ended (where, not alive * reward: a finished nav2d
    episode can report an infinite reward, its potential inside a wall, and 0 * inf is NaN)."""
    alive: jax.Array
    """() 1.0 while the episode had not ended before this step."""
    failed: jax.Array | None
    """() alive * `envs.protocol.failure` of the next state (a done that is neither a truncation nor a
    success), with `unroll(failures=True)`; else None."""
    extra: Any
    """What `act` recorded."""


def unroll(env: Env, state: State, act: Act, xs: Any, *, carry: Any = None, length: int | None = None,
           failures: bool = False, hold: bool = False, pack: bool = False) -> tuple[tuple[State, Any, jax.Array], Step]:
    """An episode from `state` (unbatched): `lax.scan` over `xs` (or `length` steps with xs None).

    Per step: act on the state, step the env, record a `Step`, alive *= 1 - done.

    Args:
      failures: record `Step.failed` (the env must follow the env protocol).
      hold: once a state is done, keep it (Brax physics stepped past an end can diverge to NaN, which would
        poison a tube's slice); otherwise the env steps on, unrecorded past the end (alive 0).
      pack: write each step as one float32 row and unpack after the scan (bools compared > 0.5, every leaf
        back to its dtype): XLA writes each scan output per step, and a dozen small outputs cost more than
        nav2d's physics. The values are the same either way.

    Returns:
      ((final env state, final carry, final alive ()), the steps (T, ...)).
    """
    unpack = {}

    def body(inner, x):
        env_state, own, alive = inner
        own, action, extra = act(own, env_state, alive, x)
        stepped = env.step(env_state, action)
        live = alive > 0
        step = Step(obs=env_state.obs, action=action, reward=jnp.where(live, stepped.reward, 0.0), alive=alive,
                    failed=alive * failure(env, stepped) if failures else None, extra=extra)
        following = alive * (1.0 - stepped.done)
        if hold:
            ended = env_state.done > 0
            stepped = jax.tree_util.tree_map(lambda old, new: jnp.where(ended, old, new), env_state, stepped)
        if pack:
            row, unpack["row"] = _packed(step)
            return (stepped, own, following), row
        return (stepped, own, following), step

    final, steps = jax.lax.scan(body, (state, carry, jnp.ones(())), xs, length=length)
    return final, jax.vmap(unpack["row"])(steps) if pack else steps


def _packed(tree) -> tuple[jax.Array, Callable[[jax.Array], Any]]:
    """(one float32 row of every leaf, the function that turns such a row back into the tree, dtypes kept)."""
    dtypes = [jnp.result_type(leaf) for leaf in jax.tree_util.tree_leaves(tree)]
    row, unravel = ravel_pytree(jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), tree))

    def unpack(packed: jax.Array):
        leaves, treedef = jax.tree_util.tree_flatten(unravel(packed))
        return treedef.unflatten([leaf > 0.5 if dtype == jnp.bool_ else leaf.astype(dtype)
                                  for leaf, dtype in zip(leaves, dtypes)])

    return row, unpack


class Trajectory(NamedTuple):
    """One episode; leading axis T = number of steps."""

    obs: jax.Array
    """(T, obs_size) observation before each action."""
    action: jax.Array
    """(T, act_size) action taken."""
    reward: jax.Array
    """(T,) reward, 0 after the episode ended."""
    alive: jax.Array
    """(T,) 1.0 while the episode had not ended before this step."""
    final_done: jax.Array
    """() 1.0 if the episode ended (termination or truncation) within T steps."""


def rollout_from(env: Env, policy: Policy, state: State, key: jax.Array, num_steps: int) -> tuple[State, Trajectory]:
    """Run `policy` for `num_steps` steps from `state` (unbatched); its key split per step."""
    (final, _, alive), steps = unroll(env, state, lambda carry, s, alive, k: (carry, policy(s.obs, k), None),
                                      jax.random.split(key, num_steps))
    return final, Trajectory(steps.obs, steps.action, steps.reward, steps.alive, 1.0 - alive)


def noisy_expert_action(expert_action: jax.Array, noise: jax.Array, *, low: float, high: float) -> jax.Array:
    """clip(a* + σ z, low, high) (action_size,), `noise` = σ z: the expert's executed action in the loop's
    supervisor mode.

    The one definition: the interactive loop's supervised steps (`loop.step.executed_action`), the noisy
    expert's tubes (`tube.systems.env_rollout`) and their diagnosis run it, so a tube of the noisy expert
    is a tube of what the loop executes (tests/loop/test_drivers_agree.py rolls both out from one key).
    """
    return jnp.clip(expert_action + noise, low, high)


def episode_keys(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(the env's reset key, the policy's key) of `episode`'s key: the host driver's demonstrations reset
    from the same key (its seed), so that both drivers of the loop start their demonstrations alike."""
    reset_key, policy_key = jax.random.split(key)
    return reset_key, policy_key


def episode(env: Env, policy: Policy, key: jax.Array, num_steps: int) -> Trajectory:
    """One episode from the env's reset distribution."""
    reset_key, policy_key = episode_keys(key)
    return rollout_from(env, policy, env.reset(reset_key), policy_key, num_steps)[1]


def episode_returns(env: Env, policy: Policy, key: jax.Array, num_episodes: int, num_steps: int) -> jax.Array:
    """Undiscounted returns, shape (num_episodes,), of parallel episodes."""
    keys = jax.random.split(key, num_episodes)
    trajs = jax.vmap(lambda k: episode(env, policy, k, num_steps))(keys)
    return trajs.reward.sum(axis=-1)


def random_policy(action_size: int) -> Policy:
    """Uniform random actions in [-1, 1]^action_size."""
    return lambda obs, key: jax.random.uniform(key, (action_size,), minval=-1.0, maxval=1.0)
