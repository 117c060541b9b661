"""HG-DAgger's gate (`loop.hg`): the expert's rule against a literal transcription, the doubt threshold it
learns, its dataset, and a scripted "human" flagging its take-overs through the host driver."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.loop import RunParams, get_algorithm
from tubedagger.loop.gates import LoopSpec, StepContext
from tubedagger.loop.hg import HGGate, HGState, ensemble_doubt
from tubedagger.loop.hysteresis import mode_init, mode_step

SPEC = LoopSpec(obs_size=2, action_size=1)


def context(novice, expert, flag=None):
    return StepContext(step=jnp.int32(0), iteration=jnp.int32(0), obs=jnp.zeros(2), novice_action=jnp.array([novice]),
                       member_actions=jnp.array([[novice]] * 5), expert_action=jnp.array([expert]),
                       key=jax.random.PRNGKey(0), expert_take_over=None if flag is None else jnp.float32(flag))


def literal_expert(distances, beta_minus, beta_plus):
    """Kelly et al.'s loop with the simulated expert, written out: who acts at each step."""
    acting, out = False, []
    for d in distances:
        if not acting and d > beta_plus:
            acting = True  # the expert takes over at this step
        out.append(acting)
        if acting and d < beta_minus:
            acting = False  # ... and hands back after it
    return out


def gate_run(gate, params, contexts):
    mode, acted = mode_init(), []
    for ctx in contexts:
        score, _ = gate.score(params, None, None, ctx, spec=SPEC)
        enter, leave = gate.thresholds(params)
        mode, out = mode_step(mode, score.enter, score.leave, enter_threshold=enter, leave_threshold=leave)
        acted.append(bool(out.expert_acts))
    return acted


def test_the_simulated_expert_takes_over_and_hands_back_as_its_rule_says():
    gate, params = HGGate(), HGGate.params(beta_minus=0.1, beta_plus=0.5)
    distances = [0.0, 0.3, 0.6, 0.4, 0.2, 0.05, 0.3, 0.7, 0.09, 0.0]
    assert gate_run(gate, params, [context(d, 0.0) for d in distances]) == literal_expert(distances, 0.1, 0.5)


def test_a_flagging_expert_decides_whatever_the_distance():
    gate, params = HGGate(), HGGate.params(beta_minus=0.1, beta_plus=0.5)
    flags = [0, 1, 1, 0, 0, 1, 0]
    far = [context(0.9, 0.0, flag) for flag in flags]  # the simulated rule would take over at every step
    assert gate_run(gate, params, far) == [bool(f) for f in flags]
    # NaN: this answer carried no flag, so the simulated rule decides that step; its take-over runs on through
    # the next step (the mode logic's hand-back comes after a step), and a flag that is down ends it after it.
    mixed = [context(0.9, 0.0, np.nan), context(0.0, 0.0, 0), context(0.0, 0.0, 0)]
    assert gate_run(gate, params, mixed) == [True, True, False]


def test_the_doubt_is_the_spectral_norm_of_the_members_covariance():
    members = jnp.array([[0.0, 1.0], [2.0, 1.0], [1.0, 3.0], [1.0, -1.0]])
    centred = np.asarray(members) - np.asarray(members).mean(0)
    expected = np.linalg.eigvalsh(centred.T @ centred / 4).max()
    np.testing.assert_allclose(float(ensemble_doubt(members)), expected, rtol=1e-5)


def test_tau_is_the_mean_doubt_of_the_last_quarter_of_the_logged_points():
    gate = HGGate(log_size=8)
    logged = [float(v) for v in range(1, 11)]  # 10 points into a ring of 8: the last 8 are 3..10
    doubts = np.zeros(8, np.float32)
    for position, value in enumerate(logged):
        doubts[position % 8] = value
    state = HGState(doubts=jnp.asarray(doubts), count=jnp.int32(len(logged)))
    np.testing.assert_allclose(float(gate.doubt_threshold(state)), np.mean([9.0, 10.0]))  # ceil(8 / 4) = 2
    few = HGState(doubts=jnp.asarray([4.0, 8.0, 0, 0, 0, 0, 0, 0]), count=jnp.int32(2))
    np.testing.assert_allclose(float(gate.doubt_threshold(few)), 8.0)  # ceil(2 / 4) = 1: the newest
    assert np.isnan(float(gate.doubt_threshold(HGState(doubts=jnp.zeros(8), count=jnp.int32(0)))))


class ScriptedHuman:
    """A "human" supervising the point mass: takes over when |x| > 0.4, hands back once |x| < 0.1, acting with
    the PD law; answers `Intervention(action, take_over)` and remembers its flags."""

    def __init__(self):
        self.acting, self.flags = False, []

    def __call__(self, obs):
        from tubedagger.host.callable_expert import Intervention
        from tubedagger.host.toy import point_mass_expert

        x = abs(float(obs[0]))
        self.acting = x > 0.4 or (self.acting and x >= 0.1)
        self.flags.append(self.acting)
        return Intervention(point_mass_expert(obs), self.acting)


def test_a_scripted_human_drives_hg_dagger_through_the_host_driver():
    from tubedagger.host.driver import HostDriver
    from tubedagger.host.toy import ENV_ID
    from tubedagger.loop import LoopConfig

    config = LoopConfig(iterations=2, eval_episodes=1, expert_episodes=1, collect_episodes=2, train_steps=10,
                        batch_size=32, hidden_sizes=(16,), stop_after_solved=None, solved_reward=29.0)
    human = ScriptedHuman()
    entry = get_algorithm("hg")
    metrics = HostDriver(gymnasium.make(ENV_ID), human, gate=entry.make_gate(), config=config).run(
        0, RunParams(gate=entry.params()))
    flagged = int(np.sum(human.flags[30:]))  # after the 30-step demonstration (its flags are dropped)
    assert metrics["collect/expert_actions"].sum() == flagged > 0  # the human acted exactly where it flagged
    assert (metrics["collect/expert_queries"] == metrics["collect/steps"]).all()  # it watched every step
    np.testing.assert_array_equal(metrics["collect/labels"], metrics["collect/expert_actions"])  # its steps only
    assert metrics["data/size"][-1] == 30 + metrics["collect/labels"].sum()
    assert metrics["diagnostics/interventions_logged"][-1] == metrics["collect/switches"].sum() > 0
    assert np.isfinite(metrics["diagnostics/doubt_threshold"][-1])


@pytest.mark.parametrize("bad", [{"members": 1}, {"log_size": 2}, {"members": True}])
def test_bad_options_are_named(bad):
    name, value = next(iter(bad.items()))
    with pytest.raises(ValueError, match=f"hg {name} = {value!r}; allowed: an int >= "):
        HGGate(**bad)
