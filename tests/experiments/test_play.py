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
    (["play", "tubedagger.host.toy:point_mass_expert"], "give --env: a registered env for a policy expert"),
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


@pytest.fixture(scope="module")
def nav_tube(tmp_path_factory):
    path = tmp_path_factory.mktemp("tube") / "nav.npz"
    assert main(["tube", "compute", "--env", "nav2d", "--batch-size", "64", "--out", str(path)]) == 0
    return path


def random_novice(folder):
    """An untrained single-network novice for nav2d, in the checkpoint format a run keeps its novice in."""
    from tubedagger.experts import load_shipped_expert, save_expert
    from tubedagger.loop.novice import novice_expert

    rng = np.random.default_rng(0)
    params = {"params": {"Dense_0": {"kernel": rng.normal(0, 1, (1, 4, 16)).astype(np.float32),
                                     "bias": np.zeros((1, 16), np.float32)},
                         "Dense_1": {"kernel": rng.normal(0, 1, (1, 16, 2)).astype(np.float32),
                                     "bias": np.zeros((1, 2), np.float32)}}}
    meta = {k: load_shipped_expert("nav2d").metadata.get(k) for k in ("env", "backend", "obs_mask")}
    return save_expert(novice_expert(params, np.zeros(4, np.float32), np.ones(4, np.float32), metadata=meta), folder)


def test_a_policy_gated_by_the_tube_is_rescued_by_the_expert_where_it_leaves(tmp_path, capsys, nav_tube):
    from tubedagger.experiments.expert_tube import resolve_for_tube
    from tubedagger.experiments.play import play_brax, play_gated
    from tubedagger.experts import load_expert
    from tubedagger.tube import load_tube

    tube, meta = load_tube(nav_tube)
    expert = resolve_for_tube(meta).expert
    bad = load_expert(random_novice(tmp_path / "bad"))
    alone = play_brax(bad, episodes=4, seed=0)
    gated = play_gated(bad, tube, expert, episodes=4, seed=0)
    assert alone.failures.all() and alone.returns.mean() < 0  # the untrained novice crashes on its own
    assert gated.switched.sum() >= 4 and gated.expert_acts.sum() > gated.result.lengths.sum() / 2
    assert gated.result.returns.mean() > 150 and not gated.result.failures.any()  # the expert took over in time
    assert (gated.switched <= gated.expert_acts).all()  # a take-over step is an expert step
    itself = play_gated(expert, tube, expert, episodes=4, seed=0)  # the expert as its own novice: inside its tube
    assert itself.expert_acts.sum() == 0 and np.nanmax(itself.ratio) < gated.beta[1]
    picture = tmp_path / "gated.png"
    code, out, _ = run(capsys, "play", tmp_path / "bad", "--tube", nav_tube, "--episodes", "4", "--figure", picture)
    assert code == 0 and "the expert took over " in out and picture.read_bytes()[:4] == b"\x89PNG"
    code, _, err = run(capsys, "play", tmp_path / "bad", "--tube", nav_tube, "--figure", tmp_path / "x.gif")
    assert code == 2 and "allowed: a .png path on such an env" in err
