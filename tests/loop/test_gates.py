"""Each gate's score on hand-worked inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.loop import (
    BCGate,
    DAggerGate,
    DistanceGate,
    DoubtClassifier,
    EnsembleGate,
    EnsembleHysteresisGate,
    LazyDistanceGate,
    LazyGate,
    LoopParams,
    LoopSpec,
    SafeGate,
    StepContext,
    TubeGate,
    RunParams,
    decide,
    episode_start,
    buffer_init,
)
from tubedagger.tube import Tube, ball_tube

SPEC = LoopSpec(obs_size=2, action_size=2)


def ctx(*, obs=(0.0, 0.0), novice=(0.0, 0.0), members=None, expert=(0.0, 0.0), step=0, iteration=0, key=0):
    novice = jnp.asarray(novice, jnp.float32)
    members = novice[None] if members is None else jnp.asarray(members, jnp.float32)
    return StepContext(step=jnp.int32(step), iteration=jnp.int32(iteration), obs=jnp.asarray(obs, jnp.float32),
                       novice_action=novice, member_actions=members, expert_action=jnp.asarray(expert, jnp.float32),
                       key=jax.random.PRNGKey(key))


def init(gate, spec=SPEC):
    buffer = buffer_init(capacity=4, obs_size=spec.obs_size, action_size=spec.action_size)
    return gate.init(jax.random.PRNGKey(0), spec=spec, buffer=buffer,
                     obs_mean=jnp.zeros(spec.obs_size), obs_std=jnp.ones(spec.obs_size))


def test_tube_ratio_ball_and_ellipse():
    tube = ball_tube([0.0, 0.1, 0.2], [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [2.0, 2.0, 4.0])
    gate = TubeGate(tube=tube)
    hp = gate.params()
    # step 1: centre (1, 0), radius 2; x = (1, 1) is at distance 1 -> 0.5.
    score = gate.score(hp, None, None, ctx(obs=(1.0, 1.0), step=1), spec=SPEC)[0]
    assert float(score.enter) == pytest.approx(0.5) and float(score.leave) == pytest.approx(0.5)
    # Past the horizon "hold" reuses the last slice: centre (2, 0), radius 4.
    assert float(gate.score(hp, None, None, ctx(obs=(2.0, 3.0), step=9), spec=SPEC)[0].enter) == pytest.approx(0.75)
    assert tuple(map(float, gate.thresholds(hp))) == (0.8, 0.5)
    # An ellipsoid: metric diag(2, 1), radius 1; offset (1, 1) -> ||(2, 1)|| = sqrt(5).
    ellipse = Tube(t=jnp.zeros(1), center=jnp.zeros((1, 2)), metric=jnp.diag(jnp.array([2.0, 1.0]))[None],
                   radius=jnp.ones(1))
    assert float(TubeGate(tube=ellipse).score(hp, None, None, ctx(obs=(1.0, 1.0)), spec=SPEC)[0].enter) == pytest.approx(np.sqrt(5))


def test_tube_outside_past_horizon_and_with_action():
    tube = ball_tube([0.0], [[0.0, 0.0]], 1.0, horizon_rule="outside")
    gate = TubeGate(tube=tube)
    assert np.isinf(float(gate.score(gate.params(), None, None, ctx(step=1), spec=SPEC)[0].enter))
    # A tube over (obs, action): the novice's proposed action is part of x.
    spec = LoopSpec(obs_size=2, action_size=1)
    with_action = TubeGate(tube=ball_tube([0.0], [[0.0, 0.0, 1.0]], 2.0))
    with_action.check(spec)
    score = with_action.score(with_action.params(), None, None, ctx(obs=(0.0, 0.0), novice=(-1.0,)), spec=spec)[0]
    assert float(score.enter) == pytest.approx(1.0)  # ||(0, 0, -1) - (0, 0, 1)|| / 2


def test_tube_dimension_mismatch():
    gate = TubeGate(tube=ball_tube([0.0], [[0.0, 0.0, 0.0, 0.0, 0.0]], 1.0))
    with pytest.raises(ValueError, match=r"tube dimension 5 .* allowed: 2 or 4"):
        gate.check(SPEC)


def test_distance():
    gate = DistanceGate()
    score = gate.score(gate.params(), None, None, ctx(novice=(0.0, 0.0), expert=(0.3, 0.4)), spec=SPEC)[0]
    assert float(score.enter) == pytest.approx(0.5) and float(score.leave) == pytest.approx(0.5)
    assert tuple(map(float, gate.thresholds(gate.params()))) == (0.5, 0.1)


def test_ensemble_menda_rule_has_independent_thresholds():
    # Members (0, 0) and (2, 0): per-dimension variance (1, 0) -> summed variance 1; mean (1, 0).
    c = ctx(novice=(1.0, 0.0), members=[[0.0, 0.0], [2.0, 0.0]], expert=(1.0, 2.0))  # distance 2
    gate = EnsembleGate()
    params = gate.params(tau=4.0, chi=0.5)
    assert float(gate.score(params, None, None, c, spec=SPEC)[0].enter) == pytest.approx(2.0)  # variance 1 / χ 0.5
    assert float(EnsembleGate(doubt="distance").score(params, None, None, c, spec=SPEC)[0].enter) == pytest.approx(0.5)
    assert float(EnsembleGate(doubt="spread").score(params, None, None, c, spec=SPEC)[0].enter) == pytest.approx(2.0)
    # The novice acts iff distance <= τ and variance <= χ: both thresholds matter, independently.
    run = RunParams(gate=gate.params(tau=2.5, chi=1.5), loop=LoopParams())
    assert not bool(decide(gate, run, None, episode_start(gate), c, spec=SPEC)[1].expert_acts)
    for tight in (gate.params(tau=1.5, chi=1.5), gate.params(tau=2.5, chi=0.9)):
        decision = decide(gate, RunParams(gate=tight, loop=LoopParams()), None, episode_start(gate), c, spec=SPEC)[1]
        assert bool(decision.expert_acts)
    enter, leave = gate.thresholds(params)
    assert float(enter) == 1.0 and np.isinf(float(leave))  # no hysteresis: checked afresh every step
    assert EnsembleGate(doubt="spread").oracle is False and EnsembleGate().oracle is True
    with pytest.raises(ValueError, match="allowed: both, spread, distance"):
        EnsembleGate(doubt="vote")


def test_ensemble_hysteresis_variant_couples_spread_and_distance():
    c = ctx(novice=(1.0, 0.0), members=[[0.0, 0.0], [2.0, 0.0]], expert=(1.0, 2.0))
    gate = EnsembleHysteresisGate()
    hp = gate.params()
    assert float(EnsembleHysteresisGate(doubt="spread").score(hp, None, None, c, spec=SPEC)[0].enter) == 1.0
    assert float(gate.score(hp, None, None, c, spec=SPEC)[0].enter) == pytest.approx(2.0)
    c = ctx(novice=(1.0, 0.0), members=[[0.0, 0.0], [2.0, 0.0]], expert=(1.0, 0.5))
    assert float(gate.score(hp, None, None, c, spec=SPEC)[0].enter) == pytest.approx(1.0)
    assert tuple(map(float, gate.thresholds(hp))) == (0.5, 0.1)


def test_lazy_scores():
    gate = LazyGate()
    hp = gate.params()
    state = init(gate)
    # beta_H = tau_sup * sum (high - low)^2 = 0.008 * 2 * 2^2 = 0.064; ||(0.16, 0.12)||^2 = 0.04.
    score = gate.score(hp, state, None, ctx(obs=(0.3, -0.2), novice=(0.0, 0.0), expert=(0.16, 0.12)), spec=SPEC)[0]
    assert float(score.leave) == pytest.approx(0.04 / 0.064, rel=1e-5)
    prob = DoubtClassifier(obs_size=2).prob(state, jnp.array([0.3, -0.2]))
    assert float(score.enter) == pytest.approx(float(prob))
    assert tuple(map(float, gate.thresholds(hp))) == (0.5, pytest.approx(0.25))


def test_lazy_update_learns_where_the_novice_deviates():
    # The novice outputs 0; the expert outputs (1, 1) where obs[0] > 0 and 0 elsewhere.
    gate = LazyGate(train_steps=300, batch_size=64)
    obs = jax.random.uniform(jax.random.PRNGKey(1), (200, 2), minval=-1, maxval=1)
    action = jnp.where(obs[:, :1] > 0, 1.0, 0.0) * jnp.ones((1, 2))
    buffer = buffer_init(capacity=200, obs_size=2, action_size=2)
    buffer = buffer.replace(obs=obs, action=action, holdout=jnp.ones(200, bool), size=jnp.int32(200))
    state = gate.update(gate.params(), init(gate), jax.random.PRNGKey(2), buffer=buffer,
                        novice_fn=lambda o: jnp.zeros(2), spec=SPEC)
    hp = gate.params()
    assert float(gate.score(hp, state, None, ctx(obs=(0.7, 0.0)), spec=SPEC)[0].enter) > 0.9
    assert float(gate.score(hp, state, None, ctx(obs=(-0.7, 0.0)), spec=SPEC)[0].enter) < 0.1


def test_lazy_distance_reads_beta_as_lazydaggers_thresholds_on_the_action_distance():
    # The reading: beta_H = beta+ labels "deviates" iff ||a - a*|| > beta+; hand back iff ||a - a*|| < beta-.
    gate = LazyDistanceGate()
    hp = gate.params(beta_minus=0.1, beta_plus=0.5)
    state = init(gate)
    score = gate.score(hp, state, None, ctx(obs=(0.3, -0.2), novice=(0.0, 0.0), expert=(0.16, 0.12)), spec=SPEC)[0]
    assert float(score.leave) == pytest.approx(0.2, rel=1e-5)  # ||(0.16, 0.12)|| = 0.2
    assert float(score.enter) == pytest.approx(float(DoubtClassifier(obs_size=2).prob(state, jnp.array([0.3, -0.2]))))
    assert tuple(map(float, gate.thresholds(hp))) == (0.5, pytest.approx(0.1))
    # Its classifier's labels: the expert's action is 0.6 away where obs[0] > 0 (> beta+ 0.5), 0.4 elsewhere (< 0.5).
    obs = jax.random.uniform(jax.random.PRNGKey(1), (200, 2), minval=-1, maxval=1)
    action = jnp.where(obs[:, :1] > 0, 0.6, 0.4) * jnp.array([[1.0, 0.0]])
    buffer = buffer_init(capacity=200, obs_size=2, action_size=2)
    buffer = buffer.replace(obs=obs, action=action, holdout=jnp.ones(200, bool), size=jnp.int32(200))
    state = LazyDistanceGate(train_steps=300, batch_size=64).update(
        hp, state, jax.random.PRNGKey(2), buffer=buffer, novice_fn=lambda o: jnp.zeros(2), spec=SPEC)
    assert float(gate.score(hp, state, None, ctx(obs=(0.7, 0.0)), spec=SPEC)[0].enter) > 0.9
    assert float(gate.score(hp, state, None, ctx(obs=(-0.7, 0.0)), spec=SPEC)[0].enter) < 0.1
    with pytest.raises(ValueError, match="p_take_over = 1.5"):
        gate.params(p_take_over=1.5)


def test_safe_has_one_threshold():
    gate = SafeGate()
    state = init(gate)
    score = gate.score(gate.params(), state, None, ctx(obs=(0.1, 0.2)), spec=SPEC)[0]
    assert float(score.enter) == float(score.leave)
    enter, leave = gate.thresholds(gate.params())
    assert float(enter) == 0.5 and np.isinf(float(leave))


def test_dagger_beta_schedules_and_frequency():
    hp = DAggerGate().params(beta0=1.0, decay=0.5)
    assert float(DAggerGate(schedule="exponential").beta(hp, 2)) == pytest.approx(0.25)
    linear = DAggerGate().params(beta0=1.0, step=0.3)
    assert DAggerGate().schedule == "linear"  # the paper's "increases linearly"
    assert float(DAggerGate().beta(linear, 2)) == pytest.approx(0.4)
    assert float(DAggerGate().beta(linear, 5)) == 0.0
    gate = DAggerGate(schedule="exponential")
    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    scores = jax.vmap(lambda k: gate.score(hp, None, None, ctx(iteration=2).replace(key=k), spec=SPEC)[0].enter)(keys)
    # Binomial(4000, 0.25): std 0.0068; 5 sigma.
    assert abs(float(jnp.mean(scores > 0.5)) - 0.25) < 0.035
    with pytest.raises(ValueError, match="allowed: linear, exponential or a callable"):
        DAggerGate(schedule="cosine")


def test_a_dagger_schedule_may_be_any_callable_and_runs_in_the_loop(nav2d, nav2d_expert):
    """imitation's BetaSchedule: β_i from a callable; here the expert acts in iteration 0 only."""
    from tubedagger.loop import LoopConfig, make_run

    first_only = lambda params, i: jnp.where(i == 0, 1.0, 0.0)  # noqa: E731
    gate = DAggerGate(schedule=first_only)
    assert float(gate.beta(gate.params(), 0)) == 1.0 and float(gate.beta(gate.params(), 3)) == 0.0
    config = LoopConfig(iterations=2, episode_length=30, eval_episodes=1, expert_episodes=1, train_steps=5,
                        stop_after_solved=None, label_all=True)
    out = jax.jit(make_run(nav2d, nav2d_expert, gate=gate, config=config))(jax.random.PRNGKey(0),
                                                                          RunParams(gate=gate.params()))
    np.testing.assert_array_equal(out["collect/expert_actions"], [30, 0])


def test_bc_never_lets_the_expert_act():
    # Through the shared step: whatever the state, BC's expert never acts, even in a collection episode.
    gate = BCGate()
    params = RunParams(gate=gate.params(), loop=LoopParams())
    episode = episode_start(gate)
    for obs in ((0.0, 0.0), (1e6, -1e6), (jnp.nan, 0.0)):
        episode, decision = decide(gate, params, None, episode, ctx(obs=obs), spec=SPEC, gated=True)
        assert not bool(decision.expert_acts) and not bool(decision.switched)
    assert not gate.interactive


def test_nan_doubt_hands_over_to_the_expert():
    # A NaN observation gives a NaN tube ratio: the expert must take over (issue: fail towards the expert).
    gate = TubeGate(tube=ball_tube([0.0], [[0.0, 0.0]], 1.0))
    params = RunParams(gate=gate.params(), loop=LoopParams())
    _, decision = decide(gate, params, None, episode_start(gate), ctx(obs=(jnp.nan, 0.0)), spec=SPEC)
    assert bool(decision.expert_acts) and bool(decision.switched)
    _, evaluation = decide(gate, params, None, episode_start(gate), ctx(obs=(jnp.nan, 0.0)), spec=SPEC, gated=False)
    assert not bool(evaluation.expert_acts)  # evaluation episodes keep the novice in control


def test_tube_gate_refuses_a_nan_tube():
    tube = ball_tube([0.0, 0.1], [[0.0, 0.0], [jnp.nan, 0.0]], 1.0)
    with pytest.raises(ValueError, match="center"):
        TubeGate(tube=tube)


def test_params_are_validated_and_unknown_names_refused():
    with pytest.raises(ValueError, match=r"beta_minus = 0.9 > beta_plus = 0.5"):
        TubeGate(tube=ball_tube([0.0], [[0.0, 0.0]], 1.0)).params(beta_minus=0.9, beta_plus=0.5)
    with pytest.raises(ValueError, match=r"no parameter 'beta_minus'; allowed: beta_plus, tau_sup, tau_auto"):
        LazyGate().params(beta_minus=0.1)
    with pytest.raises(ValueError, match=r"beta0 = 1.5; allowed: 0 <= beta0 <= 1"):
        DAggerGate().params(beta0=1.5)
    with pytest.raises(ValueError, match=r"sigma = nan"):
        LoopParams(sigma=float("nan"))
    with pytest.raises(ValueError, match=r"beta_plus = True; allowed: a real number"):
        DistanceGate().params(beta_plus=True)
