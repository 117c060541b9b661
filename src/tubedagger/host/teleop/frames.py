"""The teleop page's view of a MuJoCo env: frames of its state, drawn by MuJoCo's offscreen renderer.

    use_offscreen_gl()               # before anything imports mujoco: MUJOCO_GL=egl unless the user chose one
    frames = mujoco_frames(env)      # None: not a MuJoCo env; FramesUnavailable: no offscreen OpenGL
    frames.jpeg()                    # the env's current state as a JPEG (bytes)

A Gymnasium MuJoCo env is drawn by its own renderer (`env.unwrapped.mujoco_renderer`,
the one `render_mode="rgb_array"` uses, with the env's default camera); a
Brax task stepped from the host (`host.compiled_env`: `host-run
inverted_pendulum`) by a `mujoco.Renderer` of its MuJoCo model, at the
physical state (q, qd) of its pipeline state (`envs.protocol`), from the
model's free camera. Both render offscreen through EGL, or OSMesa with
MUJOCO_GL=osmesa. The pacer renders a frame at
each paced step, in the loop's thread (an OpenGL context belongs to the
thread that made it), and the server gives the page the latest one
(`GET /image`). Where no offscreen OpenGL can be made, `FramesUnavailable`
is one line saying what to install; the run goes on and the page shows the
observation bars.
"""

from __future__ import annotations

import io
import os

from tubedagger.experiments.play import use_offscreen_gl

INSTALL = ("install an offscreen OpenGL for MuJoCo's renderer: EGL (apt-get install libegl1) or OSMesa "
           "(apt-get install libosmesa6, then MUJOCO_GL=osmesa)")
QUALITY = 80
"""JPEG quality of a frame (a 480 x 480 frame is about 15 kB)."""


class FramesUnavailable(RuntimeError):
    """MuJoCo could not render offscreen: the one-line reason says what to install."""


class MujocoFrames:
    """JPEG frames of one Gymnasium MuJoCo env's current state (see the module docstring)."""

    def __init__(self, env):
        self.env = env.unwrapped
        self.renderer = self.env.mujoco_renderer

    def jpeg(self) -> bytes:
        """The env's current state drawn by its default camera, as JPEG bytes."""
        from PIL import Image

        pixels = self.renderer.render("rgb_array")
        out = io.BytesIO()
        Image.fromarray(pixels).save(out, format="JPEG", quality=QUALITY)
        return out.getvalue()


class BraxFrames:
    """JPEG frames of a Brax MuJoCo task stepped from the host (a `CompiledHostEnv`), at its current state."""

    def __init__(self, env, *, width: int = 320, height: int = 240):
        import mujoco

        from tubedagger.envs.protocol import physical_env

        self.env = env.unwrapped
        self.model = self.env.env.unwrapped.sys.mj_model
        self.data = mujoco.MjData(self.model)
        self.physical = physical_env(self.env.env)
        self.renderer = mujoco.Renderer(self.model, height, width)

    def jpeg(self) -> bytes:
        """The env's current state (its nominal state before the first reset) from the free camera, as JPEG."""
        import mujoco
        import numpy as np
        from PIL import Image

        if self.env.state is not None:
            q, qd = self.physical.physical_parts(self.env.state.pipeline_state)
            self.data.qpos[:], self.data.qvel[:] = np.asarray(q), np.asarray(qd)
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data)
        out = io.BytesIO()
        Image.fromarray(self.renderer.render()).save(out, format="JPEG", quality=QUALITY)
        return out.getvalue()


def mujoco_frames(env) -> MujocoFrames | BraxFrames | None:
    """Frames of `env` if it is a Gymnasium MuJoCo env or a Brax MuJoCo task stepped from the host (None
    otherwise: nav2d, the toy), checked by drawing one now, in the caller's thread; `FramesUnavailable` (its line
    names MUJOCO_GL and what to install) where MuJoCo cannot render offscreen."""
    from tubedagger.host.compiled_env import CompiledHostEnv

    base = getattr(env, "unwrapped", env)
    try:
        if getattr(base, "mujoco_renderer", None) is not None:
            frames = MujocoFrames(env)
        elif isinstance(base, CompiledHostEnv) and hasattr(getattr(base.env.unwrapped, "sys", None), "mj_model"):
            frames = BraxFrames(base)
        else:
            return None
    except Exception as error:  # a renderer that cannot be made: no OpenGL context
        raise _unavailable(error) from None
    try:
        frames.jpeg()
    except Exception as error:  # MuJoCo's FatalError, OpenGL's errors, ImportError, AttributeError of a half-made viewer
        raise _unavailable(error) from None
    return frames


def _unavailable(error: Exception) -> FramesUnavailable:
    text = str(error).splitlines()[0] if str(error) else "no message"
    return FramesUnavailable(f"no MuJoCo frames on the teleop page: MuJoCo could not render offscreen with "
                             f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({type(error).__name__}: {text}); "
                             f"{INSTALL}; the page shows the observations instead")


__all__ = ["BraxFrames", "FramesUnavailable", "MujocoFrames", "mujoco_frames", "use_offscreen_gl"]
