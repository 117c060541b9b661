"""The teleop page's view of a Gymnasium MuJoCo env: frames of its state, drawn by MuJoCo's offscreen renderer.

    use_offscreen_gl()               # before anything imports mujoco: MUJOCO_GL=egl unless the user chose one
    frames = mujoco_frames(env)      # None: not a MuJoCo env; FramesUnavailable: no offscreen OpenGL
    frames.jpeg()                    # the env's current state as a JPEG (bytes)

The env's own renderer draws it (`env.unwrapped.mujoco_renderer`, the one
`render_mode="rgb_array"` uses, with the env's default camera), offscreen
through EGL, or OSMesa with MUJOCO_GL=osmesa. The pacer renders a frame at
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


def mujoco_frames(env) -> MujocoFrames | None:
    """Frames of `env` if it is a Gymnasium MuJoCo env (None otherwise), checked by drawing one now, in the
    caller's thread; `FramesUnavailable` (its line names MUJOCO_GL and what to install) where MuJoCo cannot
    render offscreen."""
    if getattr(getattr(env, "unwrapped", env), "mujoco_renderer", None) is None:
        return None
    frames = MujocoFrames(env)
    try:
        frames.jpeg()
    except Exception as error:  # MuJoCo's FatalError, OpenGL's errors, ImportError, AttributeError of a half-made viewer
        text = str(error).splitlines()[0] if str(error) else "no message"
        raise FramesUnavailable(f"no MuJoCo frames on the teleop page: MuJoCo could not render offscreen with "
                                f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({type(error).__name__}: {text}); "
                                f"{INSTALL}; the page shows the observations instead") from None
    return frames


__all__ = ["FramesUnavailable", "MujocoFrames", "mujoco_frames", "use_offscreen_gl"]
