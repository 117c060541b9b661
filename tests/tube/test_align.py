"""Aligners (`tube.align`): the registry, the window and filter aligners on exact tubes, and the paper's
limitation on the shipped experts' own tubes: a delayed expert on the expert's path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.tube.align import (
    ALIGNERS,
    FilterAligner,
    StepAligner,
    WindowAligner,
    aligner_spec,
    make_aligner,
)
from tubedagger.tube.tube import ball_tube, ratio

T = 60
LINE = ball_tube(np.arange(T) * 0.1, np.stack([np.arange(T) * 0.1, np.zeros(T)], 1), 0.05)
"""Balls of radius 0.05 on a line, 0.1 apart: a state on slice s is outside every other slice."""


def ratios_along(tube, aligner, states):
    """(ratio (N,), slice (N,)) of states (N, n) at steps 0..N-1 through `aligner`."""

    def step(state, inputs):
        t, x = inputs
        s, state = aligner.align(tube, state, t, x)
        return state, (ratio(tube, s, x), s)

    steps = jnp.arange(states.shape[0], dtype=jnp.int32)
    out = jax.jit(lambda xs: jax.lax.scan(step, aligner.init(), (steps, xs))[1])(jnp.asarray(states, jnp.float32))
    return np.asarray(out[0]), np.asarray(out[1])


ALL = [StepAligner(), WindowAligner(w=4), WindowAligner(w=4, slack=0.1), FilterAligner(w=3, band=12)]


def test_registry_names_and_tables():
    assert list(ALIGNERS) == ["step", "window", "filter"]
    assert make_aligner("window") == WindowAligner()
    assert make_aligner({"name": "window", "w": 3, "slack": 0.2}) == WindowAligner(w=3, slack=0.2)
    aligner = FilterAligner(w=2, band=5)
    assert make_aligner(aligner) is aligner
    assert make_aligner(aligner_spec(aligner)) == aligner
    assert aligner_spec("step") == {"name": "step"}


@pytest.mark.parametrize("spec, message", [
    ("dtw", "unknown aligner 'dtw'; allowed: step, window, filter"),
    ({"w": 3}, "lacks 'name'"),
    ({"name": "window", "width": 3}, "aligner 'window' has no parameter 'width'; allowed: w, slack, max_lag"),
    ({"name": "window", "w": 0}, "aligner 'window': w = 0; allowed: an int >= 1"),
    ({"name": "window", "w": 2.5}, "w = 2.5; allowed: an int >= 1"),
    ({"name": "window", "slack": -1.0}, "slack = -1.0; allowed: a finite number >= 0"),
    ({"name": "filter", "w": 4, "band": 4}, "band = 4 < w + 1 = 5"),
    ({"name": "filter", "sharpness": 0}, "sharpness = 0; allowed: a finite number > 0"),
    (3, "allowed: a name (step, window, filter)"),
])
def test_bad_aligners_are_named(spec, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace("+", r"\+")):
        make_aligner(spec)


def test_step_aligner_is_the_episode_step():
    r, s = ratios_along(LINE, StepAligner(), LINE.center)
    np.testing.assert_array_equal(s, np.arange(T))
    assert np.all(r < 1e-5)


@pytest.mark.parametrize("k", [1, 5, 12])
def test_a_delayed_state_sequence_is_inside_with_window_and_filter_only(k):
    """x_t = c_{max(t-k, 0)}: on the path, k steps late. The step aligner judges it outside from step k."""
    delayed = LINE.center[np.maximum(np.arange(T) - k, 0)]
    r, _ = ratios_along(LINE, StepAligner(), delayed)
    assert np.all(r[k:] > 1.0)
    for aligner in ALL[1:]:
        r, s = ratios_along(LINE, aligner, delayed)
        assert np.all(r < 1e-5), (aligner, r.max())
        np.testing.assert_array_equal(s, np.maximum(np.arange(T) - k, 0))


def test_a_slowed_state_sequence_is_inside_with_window_and_filter():
    """Half the expert's pace: x_t = c_{t // 2} (each slice visited twice)."""
    slow = LINE.center[np.arange(T) // 2]
    assert np.sum(ratios_along(LINE, StepAligner(), slow)[0] > 1.0) >= T // 2 - 2
    for aligner in ALL[1:]:
        assert np.all(ratios_along(LINE, aligner, slow)[0] < 1e-5), aligner


def test_an_early_state_sequence_is_followed_up_to_w_per_step():
    """Twice the pace: the window (w >= 2) keeps up, the step aligner does not."""
    fast = LINE.center[np.minimum(2 * np.arange(T), T - 1)]
    assert np.all(ratios_along(LINE, WindowAligner(w=2), fast)[0] < 1e-5)
    assert np.all(ratios_along(LINE, FilterAligner(w=3, band=12, speed_std=2.0), fast)[0] < 1e-5)
    assert ratios_along(LINE, StepAligner(), fast)[0].max() > 1.0


@pytest.mark.parametrize("aligner", ALL, ids=lambda a: repr(a))
def test_a_state_off_the_path_is_outside_with_every_aligner(aligner):
    """A delay is forgiven; leaving the tube is not: 0.2 off the line from step 30 on."""
    delayed = np.array(LINE.center[np.maximum(np.arange(T) - 3, 0)])
    delayed[30:, 1] += 0.2
    r, s = ratios_along(LINE, aligner, delayed)
    assert np.all(r[30:] > 1.0)
    assert np.all(np.diff(s) >= 0) and np.all(np.diff(s) <= max(getattr(aligner, "w", 1), 1))


def test_max_lag_judges_a_stopped_state_out():
    """A state that stops at the start is on the path for ever under the window alone; max_lag = 5 moves
    the window on once the slice trails the step by 5, and the state is out from step 6."""
    stuck = np.repeat(LINE.center[:1], T, 0)
    assert ratios_along(LINE, WindowAligner(w=4), stuck)[0].max() < 1e-5
    r, s = ratios_along(LINE, WindowAligner(w=4, max_lag=5), stuck)
    assert np.all(r[:6] < 1e-5) and np.all(r[6:] > 1.0)
    np.testing.assert_array_equal(s[6:], np.arange(6, T) - 5)
    with pytest.raises(ValueError, match="max_lag = -1; allowed: an int >= 0"):
        WindowAligner(max_lag=-1)


def test_window_slack_keeps_the_clock_pace_where_slices_look_alike():
    """A constant tube: every slice scores the same. With slack 0 the least advance wins (the slice stays);
    with slack > 0 the nominal advance of one slice per step wins."""
    flat = ball_tube(np.arange(T), np.zeros((T, 2)), 1.0)
    x = np.zeros((T, 2))
    np.testing.assert_array_equal(ratios_along(flat, WindowAligner(w=4), x)[1], np.zeros(T))
    np.testing.assert_array_equal(ratios_along(flat, WindowAligner(w=4, slack=0.01), x)[1], np.arange(T))
    aligner = FilterAligner(w=4, band=10)
    s = ratios_along(flat, aligner, x)[1]
    assert np.all(np.diff(s) >= 0) and np.all(np.abs(s - np.minimum(aligner.mean_advance * np.arange(T), T - 1)) <= 2), s


@pytest.mark.parametrize("aligner", ALL, ids=lambda a: repr(a))
def test_horizon_rules(aligner):
    """Past the horizon: "outside" gives index T (ratio inf) for every aligner, "hold" stays inside the tube."""
    outside = LINE.replace(horizon_rule="outside")
    x = np.concatenate([LINE.center, np.repeat(LINE.center[-1:], 5, 0)])
    r, s = ratios_along(outside, aligner, x)
    assert np.all(np.isinf(r[T:])) and np.all(s[T:] >= T) and np.all(r[:T] < 1e-5)
    r, s = ratios_along(LINE, aligner, x)
    assert np.all(r < 1e-5)


def test_filter_on_a_tube_shorter_than_its_band():
    short = ball_tube(np.arange(5) * 0.1, np.stack([np.arange(5) * 0.1, np.zeros(5)], 1), 0.05)
    x = np.concatenate([short.center, np.repeat(short.center[-1:], 4, 0)])
    r, s = ratios_along(short, FilterAligner(w=2, band=16), x)
    assert np.all(r < 1e-5)
    np.testing.assert_array_equal(s, np.minimum(np.arange(9), 4))


def test_the_tube_gate_takes_aligner_names_and_carries_its_state():
    from tubedagger.loop.gates import LoopSpec, StepContext, TubeGate

    gate = TubeGate(tube=LINE, aligner={"name": "window", "w": 4})
    assert gate.aligner == WindowAligner(w=4)
    with pytest.raises(ValueError, match="unknown aligner 'nope'; allowed: step, window, filter"):
        TubeGate(tube=LINE, aligner="nope")
    spec, params = LoopSpec(obs_size=2, action_size=1), gate.params(beta_minus=0.5, beta_plus=0.8)
    delayed = LINE.center[np.maximum(np.arange(T) - 6, 0)]

    def step(state, inputs):
        t, x = inputs
        ctx = StepContext(step=t, iteration=jnp.zeros((), jnp.int32), obs=x, novice_action=jnp.zeros(1),
                          member_actions=jnp.zeros((1, 1)), expert_action=jnp.zeros(1), key=jax.random.PRNGKey(0))
        score, state = gate.score(params, None, state, ctx, spec=spec)
        return state, score.enter

    scores = jax.jit(lambda xs: jax.lax.scan(step, gate.init_step(), (jnp.arange(T), xs))[1])(delayed)
    assert float(jnp.max(scores)) < 1e-5


# --- The limitation on the shipped experts' own GoTube tubes -------------------------------------------


def _expert_case(env_name: str, horizon: int):
    from tubedagger.experiments.expert_tube import build_tube, resolve_expert
    from tubedagger.experts import expert_env
    from tubedagger.tube.gotube import GoTubeConfig

    resolved = resolve_expert(env_name, None)
    tube = build_tube(resolved, GoTubeConfig(), with_action=False, horizon=horizon)[0]
    env = expert_env(resolved.expert, episode_length=None)
    policy = resolved.expert.policy(deterministic=True)

    @jax.jit
    def expert_states(key):
        """The deterministic expert's states (horizon, obs) and alive mask from one reset."""

        def step(carry, _):
            state, alive = carry
            nxt = env.step(state, policy(state.obs, key))
            return (nxt, alive * (1.0 - nxt.done)), (state.obs, alive)

        return jax.lax.scan(step, (env.reset(key), jnp.ones(())), None, length=horizon)[1]

    return tube, expert_states


@pytest.fixture(scope="module")
def nav2d_case():
    return _expert_case("nav2d", 200)


def _delayed(states, alive, k):
    """The same trajectory k steps late (the start state held for k steps), and its alive mask."""
    index = np.maximum(np.arange(len(states)) - k, 0)
    return np.asarray(states)[index], np.asarray(alive)[index] > 0


def _check_limitation(tube, states, alive, k, offset_dim, offset):
    """The step aligner takes over (ratio > 1) on the delayed expert, window and filter never do, and all
    three take over once the state leaves the path (`offset` added to entry `offset_dim` from mid-episode)."""
    delayed, live = _delayed(states, alive, k)
    assert ratios_along(tube, StepAligner(), delayed)[0][live].max() > 1.0  # the paper's false take-over
    for aligner in (WindowAligner(), WindowAligner(slack=0.05), FilterAligner()):
        r = ratios_along(tube, aligner, delayed)[0][live]
        assert r.max() <= 1.0, (aligner, r.max())
    moved = delayed.copy()
    start = int(live.sum()) // 2
    moved[start:, offset_dim] += offset
    for aligner in (StepAligner(), WindowAligner(), WindowAligner(slack=0.05), FilterAligner()):
        r = ratios_along(tube, aligner, moved)[0]
        assert np.all(r[start:][live[start:]] > 1.0), (aligner, r[start:].min())


@pytest.mark.parametrize("k", [5, 10])
def test_nav2d_delayed_expert_no_false_take_over_with_window(nav2d_case, k):
    """nav2d's expert states k steps late: its start state held for k steps, then its own trajectory."""
    tube, expert_states = nav2d_case
    states, alive = expert_states(jax.random.PRNGKey(3))
    _check_limitation(tube, states, alive, k, offset_dim=1, offset=0.3)


@pytest.mark.slow
def test_inverted_pendulum_delayed_expert_no_false_take_over_with_window():
    """inverted_pendulum's expert states 20 steps late; leaving the path = the cart 0.3 m to the side."""
    tube, expert_states = _expert_case("inverted_pendulum", 200)
    states, alive = expert_states(jax.random.PRNGKey(3))
    _check_limitation(tube, states, alive, 20, offset_dim=0, offset=0.3)
