"""ThriftyDAgger's gate (`loop.thrifty`): its switching rule against a literal transcription of Hoque et al.'s,
thresholds that meet the target intervention rate on held-out states, a critic that learns the backup it
claims, and both gates of the newer baselines in a sweep."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.loop.buffer import buffer_add, buffer_init
from tubedagger.loop.gates import LoopSpec, StepContext
from tubedagger.loop.hysteresis import mode_init, mode_step
from tubedagger.loop.step import StepRecord
from tubedagger.loop.thrifty import ThriftyGate, Thresholds, hand_back_score, novelty, take_over_score

SPEC = LoopSpec(obs_size=2, action_size=1)


def literal_thrifty(steps, t):
    """Hoque et al.'s loop, written out: who acts at each step, for steps of (ν, Q, ‖π̂ − π*‖²)."""
    human, out = False, []
    for nu, q, distance in steps:
        if not human and (nu > t["delta_h"] or q < t["beta_h"]):
            human = True
        out.append(human)
        if human and distance < t["delta_r"] and q > t["beta_r"]:
            human = False
    return out


def test_the_switching_rule_is_hoque_et_al_s():
    t = {"delta_h": 0.2, "beta_h": 0.3, "delta_r": 0.05, "beta_r": 0.6}
    thresholds = Thresholds(novelty=jnp.float32(0.2), safety=jnp.float32(0.3), safety_back=jnp.float32(0.6),
                            discrepancy=jnp.float32(0.05))
    rng = np.random.default_rng(0)
    steps = [(rng.uniform(0, 0.3), rng.uniform(0, 1), rng.uniform(0, 0.1)) for _ in range(400)]
    mode, acted = mode_init(), []
    for nu, q, distance in steps:
        enter = take_over_score(jnp.float32(nu), jnp.float32(q), thresholds)
        leave = hand_back_score(jnp.float32(distance), jnp.float32(q), thresholds)
        mode, out = mode_step(mode, enter, leave, enter_threshold=jnp.float32(1.0), leave_threshold=jnp.float32(1.0))
        acted.append(bool(out.expert_acts))
    assert acted == literal_thrifty(steps, t)
    assert 0 < sum(acted) < len(acted)
    off = Thresholds(novelty=jnp.float32(jnp.inf), safety=jnp.float32(-jnp.inf), safety_back=jnp.float32(-jnp.inf),
                     discrepancy=jnp.float32(jnp.inf))
    assert float(take_over_score(jnp.float32(5.0), jnp.float32(-3.0), off)) <= 0.0  # both tests off: no take-over


def random_members(key, k=5, obs_size=2, action_size=1):
    """A fixed random ensemble whose spread depends on the state: member_actions(obs) -> (K, a)."""
    w = jax.random.normal(key, (k, obs_size, action_size))
    return lambda obs: jnp.tanh(jnp.einsum("i,kia->ka", obs, w))


@pytest.mark.parametrize("alpha", [0.05, 0.2])
def test_the_fitted_thresholds_meet_the_target_rate_on_held_out_states(alpha):
    """δ_h and β_h from the autonomous states of one collection: on fresh states of the same law, the share
    beyond each is α_h within ±25% (Hoque et al.'s target intervention rate)."""
    gate = ThriftyGate(autonomous_capacity=4096)
    members = random_members(jax.random.PRNGKey(1))
    novice = lambda o: jnp.clip(jnp.mean(members(o), axis=0), -1.0, 1.0)  # noqa: E731
    buffer = buffer_add(buffer_init(capacity=8, obs_size=2, action_size=1), jnp.zeros((8, 2)), jnp.zeros((8, 1)),
                        jnp.ones(8, bool))
    state = gate.init(jax.random.PRNGKey(2), spec=SPEC, buffer=buffer, obs_mean=jnp.zeros(2), obs_std=jnp.ones(2))
    seen = jax.random.normal(jax.random.PRNGKey(3), (4096, 2))
    # A critic that has learned something (count > 0 switches the risk test on); its values vary with the state.
    state = state.replace(autonomous=seen, transitions=state.transitions.replace(count=jnp.int32(1)))
    params = gate.params(alpha_h=alpha)
    fitted = gate.update(params, state, jax.random.PRNGKey(4), buffer=buffer, novice_fn=novice, spec=SPEC,
                         member_actions=members).thresholds
    fresh = jax.random.normal(jax.random.PRNGKey(5), (20000, 2))
    nu = jax.vmap(lambda o: novelty(members(o)))(fresh)
    safety = jax.vmap(lambda o: gate.safety(state, o, novice(o)))(fresh)
    for share in (float(jnp.mean(nu > fitted.novelty)), float(jnp.mean(safety < fitted.safety))):
        assert abs(share - alpha) <= 0.25 * alpha, (share, alpha)
    assert abs(float(jnp.mean(safety > fitted.safety_back)) - 0.5) < 0.05  # β_r: the median


def test_members_that_agree_exactly_give_no_nan_doubt():
    gate = ThriftyGate()
    same = lambda o: jnp.zeros((5, 1))  # noqa: E731
    buffer = buffer_add(buffer_init(capacity=8, obs_size=2, action_size=1), jnp.ones((8, 2)), jnp.zeros((8, 1)),
                        jnp.ones(8, bool))
    state = gate.init(jax.random.PRNGKey(0), spec=SPEC, buffer=buffer, obs_mean=jnp.zeros(2), obs_std=jnp.ones(2))
    state = gate.update(gate.params(), state, jax.random.PRNGKey(1), buffer=buffer, novice_fn=lambda o: jnp.zeros(1),
                        spec=SPEC, member_actions=same)
    assert float(state.thresholds.novelty) == pytest.approx(1e-12)
    assert float(take_over_score(novelty(same(None)), jnp.float32(1.0), state.thresholds)) <= 1.0  # the novice acts


def one_step_episodes(obs, failed):
    """B episodes of one step each (every step an episode end) as a StepRecord (B, 1)."""
    b = obs.shape[0]
    zeros = jnp.zeros((b, 1))
    return StepRecord(obs=obs[:, None], action=jnp.zeros((b, 1, 1)), expert_action=jnp.zeros((b, 1, 1)),
                      reward=zeros, alive=jnp.ones((b, 1)), expert_acts=zeros > 1, switched=zeros > 1,
                      failed=failed[:, None].astype(jnp.float32), score=zeros, nonfinite_obs=zeros > 1,
                      nonfinite_score=zeros > 1, nonfinite_action=zeros > 1)


@pytest.mark.parametrize("risk", ["failure", "success"])
def test_the_critic_learns_the_terminal_values_of_its_risk(risk):
    """Episodes that end at once: those with x > 0 fail. The failure critic learns Q ≈ 0 there and 1 elsewhere
    (an end without failure is safe); the success critic learns 1 where the episode ended before its
    horizon without failing (a goal) and 0 where it failed."""
    gate = ThriftyGate(risk=risk, critic_steps=800, critic_batch=128, learning_rate=3e-3)
    buffer = buffer_init(capacity=4, obs_size=2, action_size=1)
    state = gate.init(jax.random.PRNGKey(0), spec=SPEC, buffer=buffer, obs_mean=jnp.zeros(2), obs_std=jnp.ones(2))
    obs = jax.random.uniform(jax.random.PRNGKey(1), (512, 2), minval=-1, maxval=1)
    episodes = one_step_episodes(obs, obs[:, 0] > 0)
    state = jax.jit(lambda s: gate.observe(gate.params(), s, jax.random.PRNGKey(2), episodes=episodes,
                                           collect=jnp.ones(512, bool), buffer=buffer, spec=SPEC,
                                           member_actions=lambda o: jnp.zeros((5, 1))))(state)
    q_fail = float(gate.safety(state, jnp.array([0.6, 0.0]), jnp.zeros(1)))
    q_safe = float(gate.safety(state, jnp.array([-0.6, 0.0]), jnp.zeros(1)))
    # One-step episodes end before a horizon of 1 step? Their last step is the horizon: the success critic
    # counts no goal there, so both of its values go to 0; the failure critic separates them.
    if risk == "failure":
        assert q_fail < 0.2 and q_safe > 0.8, (q_fail, q_safe)
    else:
        assert abs(q_fail) < 0.2 and abs(q_safe) < 0.2, (q_fail, q_safe)
    assert int(state.transitions.count) == 512 and np.isfinite(float(state.critic_loss))


@pytest.mark.parametrize("bad, message", [({"risk": "value"}, "thrifty risk 'value'; allowed: failure, success"),
                                          ({"members": 1}, "thrifty members = 1; allowed: an int >= 2"),
                                          ({"gamma": 1.0}, r"thrifty gamma = 1.0; allowed: a float in \(0, 1\)"),
                                          ({"rate_control": "pid"},
                                           "thrifty rate_control 'pid'; allowed: track, refit"),
                                          ({"rate_step": 0.0}, r"thrifty rate_step = 0.0; allowed: a float in \(0, 1\]")])
def test_bad_options_are_named(bad, message):
    with pytest.raises(ValueError, match=message):
        ThriftyGate(**bad)


def test_thrifty_and_hg_run_in_a_sweep_with_their_diagnostics(tmp_path):
    from tubedagger.experiments import SweepConfig, load_results, run_sweep

    config = SweepConfig(name="newer", env="nav2d", seeds=(0,), algorithms=("thrifty", "hg"),
                         options={"thrifty": {"critic_steps": 10}},
                         loop={"iterations": 2, "eval_episodes": 1, "train_steps": 10, "expert_episodes": 1,
                               "episode_length": 40, "stop_after_solved": None})
    rows = load_results(run_sweep(config, tmp_path / "newer").root)
    assert set(rows["algorithm"]) == {"thrifty", "hg"}
    thrifty = rows[rows["algorithm"] == "thrifty"].sort_values("iteration")
    assert np.isfinite(thrifty["diagnostics/novelty_threshold"]).all()
    assert np.isinf(thrifty["diagnostics/safety_threshold"].iloc[0])  # no rollouts yet: the risk test is off
    assert np.isfinite(thrifty["diagnostics/safety_threshold"].iloc[1])
    hg = rows[rows["algorithm"] == "hg"]
    assert (hg["collect/expert_queries"] == hg["collect/steps"]).all()
    assert (hg["collect/labels"] == hg["collect/expert_actions"]).all()


def members_with_novelty(nu):
    """(5, 1) member actions whose novelty ν (the mean per-dimension variance) is `nu`: ±x, ±x, 0."""
    x = jnp.sqrt(nu / 0.8)
    return jnp.stack([x, -x, x, -x, 0.0 * x])[:, None]


def drifting_run(gate, state, params, *, steps, expert_steps=20, seed=0):
    """Hoque et al.'s loop over one long collection episode whose novelty grows along each autonomous run
    (ν = 0.01 t' + noise, t' the steps since the novice last took control) and restarts after the expert
    has acted `expert_steps` steps: the case a refitted quantile misses. Returns (per-step records
    (expert_acts, switched), the final step state). One compiled scan over the steps (the step loop is
    sequential: ν depends on who acted before)."""
    noise = jnp.asarray(np.random.default_rng(seed).random(steps), jnp.float32)

    def step(carry, inputs):
        mode, step_state, run, held = carry
        t, u = inputs
        ctx = StepContext(step=t, iteration=jnp.int32(1), obs=jnp.zeros(2), novice_action=jnp.zeros(1),
                          member_actions=members_with_novelty(0.01 * run + 0.02 * u), expert_action=jnp.zeros(1),
                          key=jax.random.PRNGKey(t), autonomous=~mode.supervised,
                          expert_acted_before=mode.expert_acted)
        out, step_state = gate.score(params, state, step_state, ctx, spec=SPEC)
        leave = jnp.where(held + 1 >= expert_steps, 0.0, 2.0)  # the expert hands back after expert_steps
        mode, flags = mode_step(mode, out.enter, leave, enter_threshold=jnp.float32(1.0),
                                leave_threshold=jnp.float32(1.0))
        held = jnp.where(flags.expert_acts, held + 1, 0)
        run = jnp.where(flags.expert_acts, 0.0, run + 1.0)
        return (mode, step_state, run, held), (flags.expert_acts, flags.switched)

    @jax.jit
    def scan():
        carry = (mode_init(), gate.init_step(), jnp.float32(0.0), jnp.int32(0))
        return jax.lax.scan(step, carry, (jnp.arange(steps, dtype=jnp.int32), noise))

    (_, step_state, _, _), (acts, switched) = scan()
    return list(zip(np.asarray(acts).tolist(), np.asarray(switched).tolist())), step_state


def drifting_state(gate, alpha):
    """A gate state whose reference is the previous run's novelty ν = 0.01 t, t < 100 (critic off)."""
    buffer = buffer_init(capacity=4, obs_size=2, action_size=1)
    state = gate.init(jax.random.PRNGKey(0), spec=SPEC, buffer=buffer, obs_mean=jnp.zeros(2), obs_std=jnp.ones(2))
    reference = 0.01 * jnp.arange(100.0) + 0.01
    thresholds = state.thresholds.replace(novelty=jnp.quantile(reference, 1.0 - alpha))
    combined = reference / thresholds.novelty
    full = jnp.full((gate.autonomous_capacity,), jnp.inf).at[:100].set(jnp.sort(combined))
    return state.replace(thresholds=thresholds, reference=full, reference_count=jnp.int32(100))


@pytest.mark.parametrize("alpha", [0.05, 0.1])
def test_rate_tracking_meets_the_target_where_a_refitted_quantile_misses_it(alpha):
    """Adaptive conformal inference on the take-over test: over T decisions the share that fired is within
    (1 + η) / (η T) of α_h for any sequence, and here within ±25%; the refit rule, fixed between refits,
    fires near the end of each autonomous run instead (a share far below α_h)."""
    shares = {}
    for control in ("track", "refit"):
        gate = ThriftyGate(rate_control=control, autonomous_capacity=128)
        params = gate.params(alpha_h=alpha)
        state = drifting_state(gate, alpha)
        records, step_state = drifting_run(gate, state, params, steps=4000)
        decisions = sum(1 for acts, switched in records if not acts or switched)
        fired = sum(1 for _, switched in records if switched)
        shares[control] = fired / decisions
        if control == "track":
            bound = (1 + gate.rate_step) / (gate.rate_step * decisions)
            assert abs(shares[control] - alpha) <= bound, (shares, bound)
            # α_t moved by exactly η (α_h − fired) per counted decision: the recount from the records.
            assert float(step_state.delta) == pytest.approx(gate.rate_step * (alpha * decisions - fired), abs=1e-3)
    assert abs(shares["track"] - alpha) <= 0.25 * alpha, shares
    assert shares["refit"] < 0.5 * alpha, shares


def test_observe_carries_the_tracked_level_to_the_next_episode():
    """The level α_t − α_h after a collection episode is recounted from its recorded switches, so the next
    episode starts where this one ended; an evaluation episode moves nothing."""
    gate = ThriftyGate(autonomous_capacity=128, critic_steps=1)
    params = gate.params(alpha_h=0.1)
    state = drifting_state(gate, 0.1)
    records, step_state = drifting_run(gate, state, params, steps=600)
    acts = jnp.array([[a for a, _ in records]] * 2)
    switched = jnp.array([[s for _, s in records]] * 2)
    t = acts.shape[1]
    episodes = StepRecord(obs=jnp.zeros((2, t, 2)), action=jnp.zeros((2, t, 1)), expert_action=jnp.zeros((2, t, 1)),
                          reward=jnp.zeros((2, t)), alive=jnp.ones((2, t)), expert_acts=acts, switched=switched,
                          failed=jnp.zeros((2, t)), score=jnp.zeros((2, t)), nonfinite_obs=acts & False,
                          nonfinite_score=acts & False, nonfinite_action=acts & False)
    after = gate.observe(params, state, jax.random.PRNGKey(1), episodes=episodes, collect=jnp.array([True, False]),
                         buffer=buffer_init(capacity=4, obs_size=2, action_size=1), spec=SPEC,
                         member_actions=lambda o: jnp.zeros((5, 1)))
    assert float(after.level_offset) == pytest.approx(float(step_state.delta), abs=1e-4)
    decisions = sum(1 for a, s in records if not a or s)
    assert float(after.decisions) == decisions and float(after.fired) == sum(s for _, s in records)
    diagnostics = gate.diagnostics(params, after)
    assert float(diagnostics["intervention_rate"]) == pytest.approx(float(after.fired) / decisions)
    assert float(diagnostics["rate_level"]) == pytest.approx(0.1 + float(step_state.delta), abs=1e-4)
