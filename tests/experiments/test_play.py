"""`tubedagger play`: a saved policy's returns (the episodes eval-expert scores), its picture, and its refusals."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from tubedagger.cli import main
from tubedagger.experiments.play import PlayResult, RenderError, draw


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_nav2d_plays_the_episodes_eval_expert_scores_and_draws_them(tmp_path, capsys):
    from tubedagger.experts import evaluate_expert, load_shipped_expert

    picture = tmp_path / "nav.png"
    code, out, _ = run(capsys, "play", "nav2d", "--episodes", "4", "--seed", "3", "--figure", picture)
    assert code == 0, out
    returns = evaluate_expert(load_shipped_expert("nav2d"), episodes=4, seed=3)
    mean, std = (float(v) for v in re.search(r"return (\S+) ± (\S+) over 4 episodes", out).groups())
    assert mean == pytest.approx(returns.mean(), abs=0.006) and std == pytest.approx(returns.std(ddof=1), abs=0.006)
    assert "0 failed" in out and picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = picture.read_bytes()
    code, _, err = run(capsys, "play", "nav2d", "--episodes", "1", "--figure", picture)
    assert code == 2 and "exists" in err and "--overwrite" in err and picture.read_bytes() == before
    code, _, err = run(capsys, "play", "nav2d", "--figure", tmp_path / "nav.gif")
    assert code == 2 and "allowed: a .png path" in err and not (tmp_path / "nav.gif").exists()


@pytest.mark.parametrize("argv, words", [
    (["play", "nav2d", "--episodes", "0"], "--episodes 0; allowed: an int >= 1"),
    (["play", "nav2d", "--frames", "0"], "--frames 0; allowed"),
    (["play", "tubedagger.host.toy:point_mass_expert"], "give its Gymnasium env id with --env"),
    (["play", "no_such_expert_name"], "no_such_expert_name"),
])
def test_bad_input_exits_2_naming_it(capsys, argv, words):
    code, _, err = run(capsys, *argv)
    assert code == 2 and words in err, err


def test_a_host_callable_plays_on_a_gymnasium_env(capsys):
    code, out, _ = run(capsys, "play", "tubedagger.host.toy:point_mass_expert", "--env",
                       "tubedagger.host.toy:PointMass-v0", "--episodes", "3")
    assert code == 0 and re.search(r"PointMass-v0: return \S+ ± \S+ over 3 episodes", out), out
    assert "ended before the TimeLimit" in out


def test_no_offscreen_gl_is_one_line_saying_what_to_install(tmp_path):
    class NoGL:
        def render(self, states, height, width):
            raise RuntimeError("an OpenGL platform library has not been loaded into this process")

    result = PlayResult(env="inverted_pendulum", returns=np.zeros(1), lengths=np.array([3]),
                        failures=np.zeros(1, bool), obs=np.zeros((1, 3, 4)),
                        pipeline_states={"q": np.zeros((3, 2))}, env_object=NoGL())
    with pytest.raises(RenderError, match="install an offscreen OpenGL .*libegl1.*MUJOCO_GL=osmesa"):
        draw(result, tmp_path / "ip.gif")
    assert not (tmp_path / "ip.gif").exists()


def test_a_mujoco_env_renders_a_gif_of_the_first_episode(tmp_path):
    """In a fresh process: MuJoCo picks its GL platform on import, which an earlier test may have done."""
    gif = tmp_path / "ip.gif"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    done = subprocess.run([sys.executable, "-m", "tubedagger.cli", "play", "inverted_pendulum", "--episodes", "2",
                           "--figure", str(gif), "--frames", "6"], capture_output=True, text=True, env=env,
                          timeout=600)
    if done.returncode == 1 and "could not render offscreen" in done.stderr:
        pytest.skip(f"no offscreen OpenGL on this machine: {done.stderr.strip()}")
    assert done.returncode == 0, done.stderr
    assert "inverted_pendulum: return 1000.00 ± 0.00 over 2 episodes" in done.stdout
    from PIL import Image

    with Image.open(gif) as image:
        assert image.n_frames == 6 and image.size == (320, 240)
        frames = []
        for i in range(image.n_frames):
            image.seek(i)
            frames.append(np.asarray(image.convert("RGB"), np.float32))
    assert np.ptp(frames[0]) > 50  # a drawn scene, not a blank frame
