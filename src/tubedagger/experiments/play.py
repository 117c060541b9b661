"""`tubedagger play POLICY`: run a saved policy (an expert or a kept novice) and say, or show, what it did.

    result = play_brax(load_expert("runs/demo/novices/tube-obs-..."), episodes=10, seed=0)
    print(result.summary())                                   # return mean ± std, failures, lengths
    draw(result, "novice.png")                                # nav2d: top-down picture; others: a GIF

A kept novice is stored in the expert checkpoint format (`loop.novice.novice_expert`), so experts and
novices play alike: the deterministic policy from the env's reset distribution, each episode from
`envs.rollout.episode`'s keys (the same episodes `eval-expert` scores, seed for seed).

On a Gymnasium env the policy is a host callable (`module:callable`, `host.callable_expert`): `host.gym_play.play_gym`
rolls it out into the same `PlayResult`.

With a tube (`play_gated`), the policy plays as the novice of TubeDAgger's gate, the tube's expert
taking over where the gate says so, each step the loop's collection step: how often and where a run's
kept novice would hand over; on nav2d `draw_gated` draws the tube, the paths (who acted where) and the
take-over points.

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
from tubedagger.loop.config import DEFAULT_SIGMA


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

    from tubedagger.envs.registry import env_spec
    from tubedagger.envs.rollout import episode_keys, unroll
    from tubedagger.experts.train import expert_env

    check_counts(episodes, seed)
    env = expert_env(expert)
    steps_per_episode = (int(env.episode_length) if hasattr(env, "episode_length")
                         else env_spec(expert.env_name).episode_length)
    policy = expert.policy(deterministic=True)

    def one(key):
        reset_key, policy_key = episode_keys(key)

        def act(carry, state, alive, k):
            return carry, policy(state.obs, k), state.pipeline_state if keep_frames else None

        steps = unroll(env, env.reset(reset_key), act, jax.random.split(policy_key, steps_per_episode),
                       failures=True)[1]
        return steps.obs, steps.reward, steps.alive, steps.failed, steps.extra

    outs = jax.device_get(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), episodes)))
    obs, reward, alive, failed = (np.asarray(x) for x in outs[:4])
    frames = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), outs[4]) if keep_frames else None
    return PlayResult(env=expert.env_name, returns=reward.sum(axis=1), lengths=alive.sum(axis=1).astype(int),
                      failures=failed.sum(axis=1) > 0, obs=obs, pipeline_states=frames, env_object=env)


@dataclasses.dataclass(frozen=True)
class GatedPlay:
    """A policy played as the novice of TubeDAgger's gate: who acted at each step of each episode."""

    result: PlayResult
    """The combined agent's returns, lengths, failures and observations."""
    expert_acts: np.ndarray
    """(episodes, T) bool: the expert acted (its noisy action executed)."""
    switched: np.ndarray
    """(episodes, T) bool: a novice → expert hand-over at this step."""
    ratio: np.ndarray
    """(episodes, T) the gate's enter score (the tube ratio), NaN after an episode's end."""
    tube: object
    beta: tuple[float, float]
    """(β−, β+)."""

    def summary(self) -> str:
        steps, acted = int(self.result.lengths.sum()), int(self.expert_acts.sum())
        ratio = self.ratio[np.isfinite(self.ratio)]
        return (f"gated by the tube at (β−, β+) = ({self.beta[0]:g}, {self.beta[1]:g}): the expert took over "
                f"{int(self.switched.sum())} times in {len(self.result.returns)} episodes and acted on {acted} of "
                f"{steps} steps ({100 * acted / max(steps, 1):.1f}%: {acted} expert calls); tube ratio median "
                f"{np.median(ratio):.3g}, max {np.max(ratio):.3g}")


def play_gated(policy, tube, expert, *, episodes: int = 10, seed: int = 0, beta_minus: float | None = None,
               beta_plus: float | None = None, sigma: float = DEFAULT_SIGMA) -> GatedPlay:
    """Play `policy` (a checkpoint: the novice) with TubeDAgger's gate over `tube` and `expert` taking over.

    Each step is the loop's collection step (`loop.step.gated_step`: the gate's hysteresis
    and the noisy expert's clip(a* + σz)) with the checkpoint's deterministic action as the proposal, and
    each episode's randomness the loop's (`loop.step.episode_randomness`). What it shows is what a
    collection episode of that novice would do; nothing is trained.
    """
    import jax
    import jax.numpy as jnp

    from tubedagger.envs.rollout import unroll
    from tubedagger.envs.state import physical_state, state_size
    from tubedagger.experts.train import expert_env
    from tubedagger.loop import LoopParams, RunParams, get_algorithm
    from tubedagger.loop.gates import LoopSpec
    from tubedagger.loop.step import episode_randomness, episode_start, gated_step

    check_counts(episodes, seed)
    env = expert_env(policy)
    if expert.env_name != policy.env_name:
        raise ValueError(f"the policy is for {policy.env_name!r} but the tube's expert for {expert.env_name!r}")
    entry = get_algorithm("tube")
    gate = entry.make_gate(tube=tube)
    defaults = entry.params()
    beta = (float(defaults.beta_minus if beta_minus is None else beta_minus),
            float(defaults.beta_plus if beta_plus is None else beta_plus))
    params = RunParams(gate=entry.params(beta_minus=beta[0], beta_plus=beta[1]),
                       loop=LoopParams(sigma=sigma)).as_arrays()
    spec = LoopSpec(obs_size=policy.obs_size, action_size=policy.action_size,
                    state_size=state_size(env) if gate.needs_state else None)
    gate.check(spec)  # a tube of another dimension or space: refused, naming both
    gate_state = gate.init(jax.random.PRNGKey(0), spec=spec, buffer=None, obs_mean=None, obs_std=None)
    novice, supervisor = policy.policy(deterministic=True), expert.policy(deterministic=True)
    steps = int(env.episode_length)

    def one(key):
        reset_key, gate_keys, unit_noise = episode_randomness(key, steps, spec.action_size)

        def act(episode, state, alive, inputs):
            t, k, z = inputs
            obs = state.obs
            proposed, expert_action = novice(obs, k), supervisor(obs, k)
            episode, decision, action, _ = gated_step(
                gate, params, gate_state, episode, spec=spec, obs=obs, proposed=proposed, members=proposed[None],
                expert_action=expert_action, t=t, iteration=jnp.int32(0), key=k, unit_noise=z,
                state=physical_state(env, state) if gate.needs_state else None)
            live = alive > 0
            return episode, action, (decision.expert_acts & live, decision.switched & live,
                                     jnp.where(live, decision.score, jnp.nan))

        out = unroll(env, env.reset(reset_key), act, (jnp.arange(steps, dtype=jnp.int32), gate_keys, unit_noise),
                     carry=episode_start(gate), failures=True)[1]
        return (out.obs, out.reward, out.alive, out.failed) + out.extra

    outs = jax.device_get(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), episodes)))
    obs, reward, alive, failed, acts, switched, ratio = (np.asarray(x) for x in outs)
    result = PlayResult(env=policy.env_name, returns=reward.sum(axis=1), lengths=alive.sum(axis=1).astype(int),
                        failures=failed.sum(axis=1) > 0, obs=obs, env_object=env)
    return GatedPlay(result=result, expert_acts=acts, switched=switched, ratio=ratio, tube=tube, beta=beta)


def draw_gated(gated: GatedPlay, path: str | Path, *, overwrite: bool = False) -> Path:
    """An env with a picture (`envs.picture`: nav2d): the tube with its β boundaries, each episode's path (blue
    where the novice acted, red where the expert did) and its take-over points."""
    from tubedagger.envs.registry import env_picture
    from tubedagger.io_utils import refuse_existing
    from tubedagger.tube.plot import plot_top_down

    path = Path(path)
    refuse_existing(path, overwrite=overwrite)
    picture = env_picture(gated.result.env)
    if picture is None or path.suffix.lower() != ".png":
        raise ValueError(f"--figure {path} with --tube: the gated picture is drawn for envs with a picture of "
                         f"their scene (nav2d) as a .png; allowed: a .png path on such an env (this policy is for "
                         f"{gated.result.env})")
    result = gated.result

    def paths(ax):
        picture.background(ax)
        for i, length in enumerate(np.maximum(result.lengths, 1)):
            xy, acts = result.obs[i, :length, :2], gated.expert_acts[i, :length]
            for t in range(length - 1):
                ax.plot(xy[t:t + 2, 0], xy[t:t + 2, 1], color="tab:red" if acts[t] else "tab:blue", lw=1.2,
                        alpha=0.8, zorder=5)
            takes = np.flatnonzero(gated.switched[i, :length])
            ax.scatter(xy[takes, 0], xy[takes, 1], marker="x", color="black", s=30, zorder=6,
                       label="take-over" if i == 0 and len(takes) else None)
        ax.plot([], [], color="tab:blue", label="novice acts")
        ax.plot([], [], color="tab:red", label="expert acts")

    beta_minus, beta_plus = gated.beta
    return plot_top_down(gated.tube, path, rings=(beta_plus, beta_minus),  # written to a temporary file, renamed
                         ring_labels=(rf"$\beta_+ = {beta_plus:g}$", rf"$\beta_- = {beta_minus:g}$"),
                         background=paths, metadata={"dim_names": picture.dim_names(gated.tube.dim)},
                         title=f"{result.env}: the policy gated by the tube, {len(result.returns)} episodes")


def draw(result: PlayResult, path: str | Path, *, overwrite: bool = False, width: int = 320,
         height: int = 240, fps: int = 30, frames: int | None = None) -> Path:
    """An env with a picture (`envs.picture`: nav2d): a PNG of every episode's path; MuJoCo-based Brax envs: a
    GIF of the first episode's frames (at most `frames` of them)."""
    from tubedagger.envs.registry import env_picture
    from tubedagger.io_utils import refuse_existing

    path = Path(path)
    refuse_existing(path, overwrite=overwrite)
    env = result.env_object
    picture = env_picture(result.env)
    if picture is not None:
        if path.suffix.lower() != ".png":
            raise ValueError(f"--figure {path}: {result.env} draws a picture; allowed: a .png path")
        trajectories = [o[:max(int(n), 1)] for o, n in zip(result.obs, result.lengths)]
        with atomic_output(path, overwrite=overwrite) as tmp:
            picture.draw_paths(trajectories, tmp, title=f"{result.env}: {len(trajectories)} episodes of the policy")
        return path
    if path.suffix.lower() != ".gif":
        raise ValueError(f"--figure {path}: {result.env} is drawn as an animated GIF; allowed: a .gif path")
    if result.pipeline_states is None or env is None or not hasattr(env, "render"):
        raise RenderError(f"{result.env}: no frames to render (only Brax envs built on MuJoCo models are drawn)")
    length = int(result.lengths[0]) if frames is None else min(int(result.lengths[0]), frames)
    frames = _frames(env, result.pipeline_states, length, width, height)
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


__all__ = ["GatedPlay", "PlayResult", "RenderError", "check_counts", "draw", "draw_gated", "play_brax",
           "play_gated", "use_offscreen_gl"]
