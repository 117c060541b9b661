"""`tubedagger play POLICY`: run a saved policy (an expert or a kept novice) and say, or show, what it did.

    result = play_brax(load_expert("runs/demo/novices/tube-obs-..."), episodes=10, seed=0)
    print(result.summary())                                   # return mean ± std, failures, lengths
    draw(result, "novice.png")                                # nav2d: top-down picture; others: a GIF

A kept novice is stored in the expert checkpoint format (`loop.novice.novice_expert`), so experts and
novices play alike: the deterministic policy from the env's reset distribution, each episode from
`envs.rollout.episode`'s keys (the same episodes `eval-expert` scores, seed for seed).

On a Gymnasium env the policy is a host callable (`module:callable`, `host.expert`): `host.play.play_gym`
rolls it out into the same `PlayResult`.

Pictures: nav2d draws its arena and the trajectories (PNG). The MuJoCo-based Brax envs render the first
episode's frames with MuJoCo's renderer (`Env.render`, offscreen through EGL unless MUJOCO_GL says
otherwise) into an animated GIF (Pillow, a matplotlib dependency). Where no offscreen OpenGL can be made,
`RenderError` says what to install.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from tubedagger.io_utils import atomic_output


class RenderError(OSError):
    """No frames could be rendered (no offscreen OpenGL, or an env MuJoCo cannot draw): the system lacks something,
    so the CLI exits 1 with its one line."""


def use_offscreen_gl() -> None:
    """MUJOCO_GL=egl unless the user chose a platform: MuJoCo reads it once, when it is first imported, so this runs
    before anything imports mujoco (a GIF asked for after that renders with whatever platform MuJoCo chose)."""
    os.environ.setdefault("MUJOCO_GL", "egl")


@dataclasses.dataclass(frozen=True)
class PlayResult:
    """What a policy did in `episodes` episodes."""

    env: str
    returns: np.ndarray
    """(episodes,) undiscounted return."""
    lengths: np.ndarray
    """(episodes,) live steps."""
    failures: np.ndarray
    """(episodes,) bool: ended by failure (Brax envs: the env protocol's `failure`; Gymnasium: ended early)."""
    obs: np.ndarray
    """(episodes, T, m) observations, held after an episode's end."""
    failure_words: str = "failed"
    pipeline_states: object = None
    """Brax envs: the first episode's pipeline states (a pytree with a leading (T,) axis), for frames."""
    env_object: object = None

    def summary(self) -> str:
        n = len(self.returns)
        std = float(self.returns.std(ddof=1)) if n > 1 else 0.0
        return (f"{self.env}: return {self.returns.mean():.2f} ± {std:.2f} over {n} episode{'s' if n != 1 else ''} "
                f"(min {self.returns.min():.2f}, max {self.returns.max():.2f}); {int(self.failures.sum())} "
                f"{self.failure_words}; length {self.lengths.mean():.0f} steps on average")


def check_counts(episodes: int, seed: int) -> None:
    if not (isinstance(episodes, (int, np.integer)) and episodes >= 1):
        raise ValueError(f"--episodes {episodes!r}; allowed: an int >= 1")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"--seed {seed!r}; allowed: an int >= 0")


def play_brax(expert, *, episodes: int = 10, seed: int = 0, keep_frames: bool = False) -> PlayResult:
    """Roll the checkpoint's deterministic policy out on the env it was trained for (Brax API)."""
    import jax
    import jax.numpy as jnp

    from tubedagger.envs.protocol import failure
    from tubedagger.envs.registry import env_spec
    from tubedagger.envs.rollout import episode_keys
    from tubedagger.experts.train import expert_env

    check_counts(episodes, seed)
    env = expert_env(expert)
    steps = int(env.episode_length) if hasattr(env, "episode_length") else env_spec(expert.env_name).episode_length
    policy = expert.policy(deterministic=True)

    def one(key):
        reset_key, policy_key = episode_keys(key)

        def step(carry, k):
            state, alive = carry
            nxt = env.step(state, policy(state.obs, k))
            out = (state.obs, alive * nxt.reward, alive, alive * failure(env, nxt))
            if keep_frames:
                out = out + (state.pipeline_state,)
            return (nxt, alive * (1.0 - nxt.done)), out

        return jax.lax.scan(step, (env.reset(reset_key), jnp.ones(())), jax.random.split(policy_key, steps))[1]

    outs = jax.device_get(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), episodes)))
    obs, reward, alive, failed = (np.asarray(x) for x in outs[:4])
    frames = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), outs[4]) if keep_frames else None
    return PlayResult(env=expert.env_name, returns=reward.sum(axis=1), lengths=alive.sum(axis=1).astype(int),
                      failures=failed.sum(axis=1) > 0, obs=obs, pipeline_states=frames, env_object=env)


def draw(result: PlayResult, path: str | Path, *, overwrite: bool = False, width: int = 320,
         height: int = 240, fps: int = 30) -> Path:
    """nav2d: a PNG of every episode's path; MuJoCo-based Brax envs: a GIF of the first episode's frames."""
    from tubedagger.io_utils import refuse_existing

    path = Path(path)
    refuse_existing(path, overwrite=overwrite)
    env = result.env_object
    if result.env == "nav2d":
        if path.suffix.lower() != ".png":
            raise ValueError(f"--figure {path}: nav2d draws a picture; allowed: a .png path")
        trajectories = [o[:max(int(n), 1)] for o, n in zip(result.obs, result.lengths)]
        with atomic_output(path, overwrite=overwrite) as tmp:
            env.render(trajectories, str(tmp), title=f"nav2d: {len(trajectories)} episodes of the policy")
        return path
    if path.suffix.lower() != ".gif":
        raise ValueError(f"--figure {path}: {result.env} is drawn as an animated GIF; allowed: a .gif path")
    if result.pipeline_states is None or env is None or not hasattr(env, "render"):
        raise RenderError(f"{result.env}: no frames to render (only Brax envs built on MuJoCo models are drawn)")
    frames = _frames(env, result.pipeline_states, int(result.lengths[0]), width, height)
    from PIL import Image

    images = [Image.fromarray(np.asarray(f, np.uint8)) for f in frames]
    with atomic_output(path, overwrite=overwrite) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def _frames(env, pipeline_states, length: int, width: int, height: int) -> list[np.ndarray]:
    """The first `length` states drawn by MuJoCo's offscreen renderer (`use_offscreen_gl`)."""
    import jax

    states = [jax.tree_util.tree_map(lambda x, t=t: x[t], pipeline_states) for t in range(max(length, 1))]
    try:
        return list(env.render(states, height=height, width=width))
    except Exception as error:  # MuJoCo raises FatalError, OpenGL NullFunctionError, ImportError, ...
        gl = os.environ.get("MUJOCO_GL")
        raise RenderError(f"MuJoCo could not render offscreen with MUJOCO_GL={gl} ({type(error).__name__}: "
                          f"{str(error).splitlines()[0] if str(error) else 'no message'}); install an offscreen "
                          "OpenGL (EGL: apt install libegl1; or OSMesa: apt install libosmesa6 and set "
                          "MUJOCO_GL=osmesa), or leave out --figure") from None


__all__ = ["PlayResult", "RenderError", "check_counts", "draw", "play_brax", "use_offscreen_gl"]
