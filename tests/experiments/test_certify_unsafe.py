"""Unsafe sets in the loop (the paper's optional check): collection steps whose state lies in an unsafe box,
or whose compared tube slice meets one, are counted per iteration and in the run totals."""

import jax
import numpy as np
import pytest

from tubedagger.loop import LoopConfig, RunParams, TubeGate, make_run
from tubedagger.loop.run import check_unsafe
from tubedagger.tube.tube import ball_tube

CONFIG = LoopConfig(iterations=2, episode_length=30, eval_episodes=1, expert_episodes=1, train_steps=5,
                    stop_after_solved=None)


@pytest.mark.parametrize("boxes, message", [
    ([[0.0, 1.0, 2.0]], "shape \\(1, 3\\)"),
    ([[0.0] * 5 + [1.0] * 5], "1 <= k <= 4"),
    ([[1.0, 0.0]], "box 0 = \\[1.0, 0.0\\] has lo > hi"),
    ([[0.0, float("nan")]], "finite"),
])
def test_bad_boxes_are_named(boxes, message):
    with pytest.raises(ValueError, match=message):
        check_unsafe(boxes, 4)


@pytest.mark.slow
def test_unsafe_states_and_slices_are_counted(nav2d):
    """nav2d starts at (4, 0) and stays near it for the first steps: a box around the start holds states of
    every collection episode and meets the first slices of a tube around the start; a far box meets neither.
    The counts cover the live collection steps only."""
    from tubedagger.experts import load_shipped_expert

    expert = load_shipped_expert("nav2d")
    centre = np.tile([4.0, 0.0, 0.0, 0.0], (30, 1))
    centre[10:, 0] -= 3.0  # slices from 10 on lie 3 m away from the start box
    gate = TubeGate(tube=ball_tube(np.arange(30) * 0.05, centre, 0.5), aligner="window")
    near, far = [[3.8, -0.2, 4.2, 0.2]], [[-4.5, 2.5, -4.4, 2.6]]
    run = jax.jit(jax.vmap(make_run(nav2d, expert, gate=gate, config=CONFIG, unsafe=near + far),
                           in_axes=(0, None)))
    m = jax.device_get(run(jax.random.split(jax.random.PRNGKey(0), 2), RunParams(gate=gate.params())))
    assert np.all(m["collect/unsafe_states"] >= 1) and np.all(m["collect/unsafe_slices"] >= 1)
    assert np.all(m["collect/unsafe_slices"] <= 30)
    np.testing.assert_array_equal(m["run/unsafe_states"], m["collect/unsafe_states"].sum(-1))
    far_run = jax.jit(make_run(nav2d, expert, gate=gate, config=CONFIG, unsafe=far))
    m = jax.device_get(far_run(jax.random.PRNGKey(0), RunParams(gate=gate.params())))
    assert int(m["run/unsafe_states"]) == 0 and int(m["run/unsafe_slices"]) == 0


def test_a_sweep_names_unsafe_boxes_checked_up_front_and_in_the_cell_id():
    from tubedagger.experiments import plan
    from tubedagger.experiments.config import sweep_from_dict

    base = {"name": "u", "env": "nav2d", "seeds": [0], "algorithms": ["tube"], "thresholds": {"tube": [[0.5, 1.0]]}}
    plain, boxed = sweep_from_dict(base), sweep_from_dict({**base, "unsafe": [[3.8, -0.2, 4.2, 0.2]]})
    assert boxed.unsafe == [[pytest.approx(3.8), pytest.approx(-0.2), pytest.approx(4.2), pytest.approx(0.2)]]
    assert "unsafe" not in plain.to_dict() and "unsafe" in boxed.to_dict()
    assert plan(plain, "h")[0].cell_id != plan(boxed, "h")[0].cell_id
    with pytest.raises(ValueError, match="unsafe: unsafe box 0 = .* has lo > hi"):
        sweep_from_dict({**base, "unsafe": [[1.0, 0.0]]})
    with pytest.raises(ValueError, match="unsafe: .*1 <= k <= 4"):
        sweep_from_dict({**base, "unsafe": [[0.0] * 5 + [1.0] * 5]})
