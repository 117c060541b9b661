"""The teleop page's view of a MuJoCo env: `host-run InvertedPendulum-v5 --expert browser` (Gymnasium) and
`host-run inverted_pendulum --expert browser` (the Brax task stepped from the host) draw the env with MuJoCo's
offscreen renderer at each paced step and serve the latest frame (GET /image, a JPEG); where no offscreen OpenGL
can be made, one line says what to install and the run goes on."""

import io
import json
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest
from conftest import TOY_ID  # at import, as every host test does: inside a test `conftest` may be tests/loop's

from tubedagger.host.teleop.frames import INSTALL, FramesUnavailable, mujoco_frames


def test_no_offscreen_gl_is_one_line_saying_what_to_install():
    class NoGL:
        def render(self, render_mode):
            raise RuntimeError("an OpenGL platform library has not been loaded into this process")

    class Env:
        unwrapped = None
        mujoco_renderer = NoGL()

    Env.unwrapped = Env()
    with pytest.raises(FramesUnavailable) as caught:
        mujoco_frames(Env())
    line = str(caught.value)
    assert "\n" not in line and "MUJOCO_GL=" in line and INSTALL in line and "libegl1" in line


def test_an_env_without_mujoco_has_no_frames():
    import gymnasium

    assert mujoco_frames(gymnasium.make(TOY_ID)) is None


def get(url):
    with urllib.request.urlopen(url, timeout=10) as reply:
        return reply.headers.get("Content-Type"), reply.read()


@pytest.mark.parametrize("env_id,person,size", [
    ("InvertedPendulum-v5", "tubedagger.host.experts:lqr_inverted_pendulum", (480, 480)),
    ("inverted_pendulum", "tubedagger.host.experts:shipped_expert", (240, 320)),
])
def test_the_page_is_given_mujoco_frames_of_a_mujoco_env(tmp_path, env_id, person, size):
    """In a fresh process: MuJoCo picks its OpenGL platform when first imported, which this one has done."""
    command = [sys.executable, "-m", "tubedagger.cli", "host-run", env_id, str(tmp_path / "run"),
               "--expert", "browser", "--algorithms", "hg", "--iterations", "1", "--expert-episodes", "1",
               "--eval-episodes", "1", "--train-steps", "20", "--episode-length", "40", "--solved-reward", "39",
               "--hidden-sizes", "16", "--batch-size", "32", "--no-report", "--teleop-rate", "20",
               "--teleop-simulate", person, "--teleop-delay", "0",
               "--teleop-latency", "0"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, images = [], []
    try:
        for line in process.stdout:
            lines.append(line)
            if "no MuJoCo frames on the teleop page" in line:
                assert INSTALL in line
                pytest.skip(f"no offscreen OpenGL on this machine: {line.strip()}")
            if line.startswith("teleop page: "):
                break
        url = lines[-1].split(": ", 1)[1].strip()
        base, token = url.split("?")[0], url.split("token=")[1]
        seq, deadline = 0, time.monotonic() + 120
        while len(images) < 2 and time.monotonic() < deadline:
            _, body = get(f"{base}frame?after={seq}&token={token}")
            frame = json.loads(body)
            seq = frame["seq"]
            if frame.get("image") and frame["image"] not in [n for n, _ in images]:
                kind, jpeg = get(f"{base}image?token={token}")
                assert kind == "image/jpeg"
                images.append((frame["image"], jpeg))
        lines += process.stdout.readlines()
        assert process.wait(timeout=120) == 0, "".join(lines)
    finally:
        if process.poll() is None:
            process.kill()
    from PIL import Image

    assert len(images) == 2, "".join(lines)
    pixels = [np.asarray(Image.open(io.BytesIO(jpeg))) for _, jpeg in images]
    assert all(p.shape == (*size, 3) for p in pixels)
    assert all(p.std() > 5 for p in pixels)  # the cart and the pole drawn, not a blank frame
