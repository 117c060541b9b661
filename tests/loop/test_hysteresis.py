"""The mode logic against a literal plain-Python transcription of Algorithm 1."""

import jax
import jax.numpy as jnp
import numpy as np

from tubedagger.loop import mode_init, mode_step


def reference(enter, leave, beta_plus, beta_minus):
    """Algorithm 1's inner loop, line by line; returns (expert acts, hand-overs) per step."""
    mode = "autonomous"
    acted_before = False
    expert, switches = [], []
    for g_in, g_out in zip(enter, leave):
        if mode == "supervisor" or g_in > beta_plus:
            acts = True
            # a* is labelled and executed here; the hand-back test comes after it.
            mode = "autonomous" if g_out < beta_minus else "supervisor"
        else:
            acts = False
        switches.append(acts and not acted_before)
        expert.append(acts)
        acted_before = acts
    return np.array(expert), np.array(switches)


@jax.jit
def scanned(enter, leave, beta_plus, beta_minus):
    def body(state, scores):
        state, out = mode_step(state, scores[0], scores[1], enter_threshold=beta_plus, leave_threshold=beta_minus)
        return state, (out.expert_acts, out.switched)

    return jax.lax.scan(body, mode_init(), (enter, leave))[1]


def test_matches_reference_on_random_sequences():
    rng = np.random.default_rng(0)
    trials, n = 300, 60
    enter = rng.uniform(0, 1.5, (trials, n)).astype(np.float32)
    # Half the trials use one score for both tests (tube, distance), half a
    # separate hand-back score (LazyDAgger's measured discrepancy).
    leave = np.where(np.arange(trials)[:, None] % 2 == 0, enter, rng.uniform(0, 1.5, (trials, n))).astype(np.float32)
    betas = np.sort(rng.uniform(0, 1.5, (trials, 2)), axis=1).astype(np.float32)
    got_expert, got_switch = jax.vmap(scanned)(jnp.asarray(enter), jnp.asarray(leave), betas[:, 1], betas[:, 0])
    for trial in range(trials):
        want_expert, want_switch = reference(enter[trial], leave[trial], betas[trial, 1], betas[trial, 0])
        np.testing.assert_array_equal(np.asarray(got_expert[trial]), want_expert, err_msg=f"trial {trial}")
        np.testing.assert_array_equal(np.asarray(got_switch[trial]), want_switch, err_msg=f"trial {trial}")
    # The random sequences exercise every branch: take-overs, holds, hand-backs.
    assert 0.1 < float(np.mean(np.asarray(got_expert))) < 0.9 and int(np.sum(np.asarray(got_switch))) > 100


def test_hand_worked_hysteresis():
    # beta- = 0.3, beta+ = 0.7: take over at 0.8, stay through 0.5 (between the
    # thresholds), act on the step where 0.2 < beta-, then autonomous again.
    enter = jnp.array([0.1, 0.8, 0.5, 0.2, 0.5, 0.9, 0.1])
    expert, switched = scanned(enter, enter, 0.7, 0.3)
    assert np.asarray(expert).tolist() == [False, True, True, True, False, True, True]
    assert np.asarray(switched).tolist() == [False, True, False, False, False, True, False]


def test_switch_back_on_the_same_step():
    # The take-over step itself may hand back when its leave score is below beta-.
    enter = jnp.array([0.9, 0.9, 0.1])
    leave = jnp.array([0.0, 0.0, 0.0])
    expert, switched = scanned(enter, leave, 0.5, 0.2)
    assert np.asarray(expert).tolist() == [True, True, False]
    # The expert acted on consecutive steps: one hand-over, not two.
    assert np.asarray(switched).tolist() == [True, False, False]
    want_expert, want_switch = reference(np.asarray(enter), np.asarray(leave), 0.5, 0.2)
    assert want_expert.tolist() == [True, True, False] and want_switch.tolist() == [True, False, False]


def test_infinite_leave_threshold_has_no_memory():
    # SafeDAgger / DAgger: the expert acts exactly where the score exceeds beta+.
    enter = jnp.array([0.1, 0.9, 0.2, 0.9, 0.9, 0.0])
    expert, switched = scanned(enter, enter, 0.5, jnp.inf)
    assert np.asarray(expert).tolist() == [False, True, False, True, True, False]
    assert np.asarray(switched).tolist() == [False, True, False, True, False, False]


def test_nan_scores_are_maximal_doubt():
    # A NaN enter score takes over; a NaN leave score never hands back.
    expert, switched = scanned(jnp.array([jnp.nan, 0.1, 0.1]), jnp.array([jnp.nan, jnp.nan, 0.1]), 0.5, 0.2)
    assert np.asarray(expert).tolist() == [True, True, True]
    assert np.asarray(switched).tolist() == [True, False, False]
    # A finite leave score below β− hands back after a NaN take-over.
    expert, _ = scanned(jnp.array([jnp.nan, 0.1]), jnp.array([0.1, 0.1]), 0.5, 0.2)
    assert np.asarray(expert).tolist() == [True, False]


def test_vmaps_over_episodes():
    enter = jnp.array([[0.9, 0.1], [0.1, 0.9]])
    state, out = jax.vmap(lambda g: mode_step(mode_init(), g, g, enter_threshold=0.5, leave_threshold=0.2))(enter[:, 0])
    assert np.asarray(out.expert_acts).tolist() == [True, False]
    assert np.asarray(state.supervised).tolist() == [True, False]
