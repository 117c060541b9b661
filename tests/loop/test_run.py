"""The compiled loop on nav2d: reproducibility, vmap, progress, bad input, and end-to-end learning.

Budgets are small (episodes of 110 steps, 4 iterations); compiling a run
(~5-10 s on 2 cores) dominates and running one takes ~0.2 s, so each program is compiled once per module: the
tube run's host-driven pieces (`tube_batch`, compiled for a batch of one run, then run for any key and gate
parameters) and the state-tube run (`state_tube_run`) serve several tests.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.envs import Trajectory
from tubedagger.loop import (
    NOT_SOLVED,
    BCGate,
    DAggerGate,
    EnsembleGate,
    LazyGate,
    LoopConfig,
    LoopParams,
    RunParams,
    TubeGate,
    compile_batch,
    iteration_metrics,
    make_program,
    make_run,
    run_totals,
    stack,
    until_solved_nan,
    vmap_grid,
)
from tubedagger.tube import ball_tube

# No demonstrations: the first novice is untrained, so every label it learns
# from had to come through the gate.
CONFIG = LoopConfig(iterations=4, episode_length=110, eval_episodes=4, expert_episodes=0, train_steps=200,
                    batch_size=128)
SOLVED = 150.0


@pytest.fixture(scope="module")
def tube_batch(nav2d, nav2d_expert, nav2d_tube):
    """The tube run's programs (`loop.drive`) compiled once for a batch of one run; `one_run` runs them."""
    gate = TubeGate(tube=nav2d_tube)
    program = make_program(nav2d, nav2d_expert, gate=gate, config=CONFIG)
    return compile_batch(program, jax.random.PRNGKey(0)[None], stack([RunParams(gate=gate.params())])), gate


def one_run(batch, key, hparams, progress_fn=None):
    """The metrics of one run (key, RunParams) through a batch of one compiled run (`tube_batch`)."""
    metrics = batch.run(key[None], stack([hparams]), progress_fn=progress_fn)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[0], metrics)


@pytest.fixture(scope="module")
def tube_metrics(tube_batch):
    """One run driven from the host (`loop.drive`), with its progress calls."""
    batch, gate = tube_batch
    calls = []
    metrics = one_run(batch, jax.random.PRNGKey(0), RunParams(gate=gate.params()),
                      progress_fn=lambda i, out: calls.append((i, out)))
    return metrics, calls


@pytest.fixture(scope="module")
def state_tube_run(nav2d, nav2d_expert, nav2d_tube):
    """The one-program run (`jax.jit(make_run(...))`) of the tube read over the physical state."""
    gate = TubeGate(tube=nav2d_tube.replace(coordinates="state"))
    return jax.jit(make_run(nav2d, nav2d_expert, gate=gate, config=CONFIG)), RunParams(gate=gate.params()), gate


def test_metrics_shapes_and_progress(tube_metrics):
    metrics, calls = tube_metrics
    for name in ("eval/reward", "collect/reward", "collect/switches", "collect/expert_actions", "collect/labels",
                 "collect/novice_fraction", "collect/failures", "collect/score_mean", "train/loss", "data/size"):
        assert np.shape(metrics[name]) == (4,), name
    for name in ("run/solved", "run/solved_iteration", "run/switches_until_solved",
                 "run/expert_actions_until_solved", "run/best_eval_reward", "run/final_novice_fraction"):
        assert np.shape(metrics[name]) == (), name
    assert [i for i, _ in calls] == [0, 1, 2, 3]
    assert calls[1][1]["eval/reward"][0] == metrics["eval/reward"][1]
    # Without demonstrations the dataset holds exactly the collected labels.
    assert np.asarray(metrics["data/size"]).tolist() == np.cumsum(metrics["collect/labels"]).tolist()
    assert np.all(np.asarray(metrics["collect/labels"]) == np.asarray(metrics["collect/expert_actions"]))
    # The tube gate asks the expert only when it acts.
    np.testing.assert_array_equal(metrics["collect/expert_queries"], metrics["collect/expert_actions"])
    assert np.all(np.isfinite(metrics["eval/reward"]))


def test_tube_reaches_the_solved_reward(tube_metrics):
    metrics, _ = tube_metrics
    assert metrics["eval/reward"][0] < SOLVED  # the untrained novice crashes
    assert metrics["collect/expert_actions"][0] > 0  # ... so the tube handed over
    assert bool(metrics["run/solved"]) and int(metrics["run/solved_iteration"]) >= 1
    assert int(metrics["run/expert_actions_until_solved"]) == int(
        np.sum(metrics["collect/expert_actions"][: int(metrics["run/solved_iteration"])]))
    assert metrics["collect/failures"][0] == 0  # the expert kept the combined agent safe


def test_same_key_same_metrics(tube_batch, tube_metrics, state_tube_run):
    # Both drivers: the host-driven pieces (the tube run; its first run, with progress calls, is the fixture's)
    # and the one program (the state-tube run).
    batch, gate = tube_batch
    run, hparams, _ = state_tube_run
    drivers = {"driven": lambda key: one_run(batch, key, RunParams(gate=gate.params())),
               "one program": lambda key: jax.device_get(run(key, hparams))}
    for driver, run_one in drivers.items():
        first = tube_metrics[0] if driver == "driven" else run_one(jax.random.PRNGKey(0))
        again = run_one(jax.random.PRNGKey(0))
        leaves = zip(jax.tree_util.tree_leaves_with_path(first), jax.tree_util.tree_leaves(again))  # the dataset too
        for (path, value), repeated in leaves:
            np.testing.assert_array_equal(np.asarray(repeated), np.asarray(value),
                                          err_msg=f"{driver} {jax.tree_util.keystr(path)}")
        other = run_one(jax.random.PRNGKey(1))
        assert not np.array_equal(np.asarray(other["collect/score_mean"]),
                                  np.asarray(first["collect/score_mean"])), driver


def test_vmapped_grid_equals_separate_runs(tube_batch, nav2d, nav2d_expert, nav2d_tube):
    # The separate runs go through the host-driven pieces (compiled already; they compute the numbers of
    # `jax.jit(make_run(...))`, test_drive.py), the grid through `jax.jit(vmap_grid(make_run(...)))`.
    batch, _ = tube_batch
    gate = TubeGate(tube=nav2d_tube)
    hparams = [RunParams(gate=gate.params(beta_minus=0.5, beta_plus=0.8)),
               RunParams(gate=gate.params(beta_minus=0.2, beta_plus=0.5), loop=LoopParams(sigma=0.0))]
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    grid = vmap_grid(make_run(nav2d, nav2d_expert, gate=gate, config=CONFIG))
    batched = jax.device_get(jax.jit(grid)(keys, stack(hparams)))
    assert np.shape(batched["eval/reward"]) == (2, 2, 4) and np.shape(batched["run/solved"]) == (2, 2)
    for s in range(2):
        for c in range(2):
            single = one_run(batch, keys[s], hparams[c])
            one = jax.tree_util.tree_map(lambda x: np.asarray(x)[s, c], batched)  # the final dataset too
            for (path, value), got in zip(jax.tree_util.tree_leaves_with_path(single), jax.tree_util.tree_leaves(one)):
                np.testing.assert_allclose(got, np.asarray(value), rtol=1e-5, atol=1e-5,
                                           err_msg=f"{jax.tree_util.keystr(path)} seed {s} config {c}")


@pytest.mark.parametrize("gate, demos", [
    (EnsembleGate(), 0),
    (DAggerGate(), 0),
    # LazyDAgger's classifier learns from held-out labels: it starts from demonstrations.
    (LazyGate(), 1),
], ids=["ensemble", "dagger", "lazy"])
def test_baselines_reach_the_solved_reward(nav2d, nav2d_expert, gate, demos):
    config = dataclasses.replace(CONFIG, expert_episodes=demos, label_all=gate.name == "dagger")
    run = jax.jit(make_run(nav2d, nav2d_expert, gate=gate, config=config))
    metrics = jax.device_get(run(jax.random.PRNGKey(0), RunParams(gate=gate.params())))
    assert bool(metrics["run/solved"]), metrics["eval/reward"]
    if demos == 0:
        assert metrics["eval/reward"][0] < SOLVED
        assert int(metrics["run/expert_actions_until_solved"]) > 0
    assert int(np.sum(metrics["collect/expert_actions"])) > 0
    # Oracle gates (the ensemble's distance) and label-all DAgger ask the expert at every step; lazy only when it acts.
    asked = metrics["collect/steps"] if gate.name in ("ensemble", "dagger") else metrics["collect/expert_actions"]
    np.testing.assert_array_equal(metrics["collect/expert_queries"], asked)
    # The demonstrations' calls: one per live step of each fresh expert episode, the same every iteration.
    demo_calls = metrics["data/demo_queries"]
    assert (demo_calls == demo_calls[0]).all() and int(metrics["run/demo_queries"]) == demo_calls[0]
    assert (demo_calls[0] == 0) if demos == 0 else (0 < demo_calls[0] <= demos * CONFIG.episode_length)
    assert int(metrics["run/expert_queries"]) == int(np.sum(np.where(metrics["iteration/active"],
                                                                     metrics["collect/expert_queries"], 0)))


def test_run_totals_hand_worked():
    per = {
        "eval/solved": jnp.array([False, False, True, True]),
        "eval/reward": jnp.array([1.0, 5.0, 160.0, 150.0]),
        "collect/switches": jnp.array([3, 2, 7, 1]),
        "collect/switches_flag_diff": jnp.array([2, 2, 6, 0]),
        "collect/expert_actions": jnp.array([30, 20, 70, 10]),
        "collect/labels": jnp.array([30, 20, 70, 10]),
        "collect/expert_queries": jnp.array([40, 25, 90, 10]),
        "collect/novice_fraction": jnp.array([0.1, 0.5, 0.8, 0.9]),
    }
    totals = jax.device_get(run_totals(per))
    assert bool(totals["run/solved"]) and int(totals["run/solved_iteration"]) == 2
    assert int(totals["run/switches_until_solved"]) == 5  # collections 0 and 1 trained the solving novice
    assert int(totals["run/expert_actions_until_solved"]) == 50
    assert int(totals["run/expert_queries_until_solved"]) == 65
    assert float(totals["run/best_eval_reward"]) == 160.0 and float(totals["run/final_novice_fraction"]) == pytest.approx(0.9)
    solved_first = jax.device_get(run_totals({**per, "eval/solved": jnp.array([True, False, False, False])}))
    assert int(solved_first["run/switches_until_solved"]) == 0 and int(solved_first["run/solved_iteration"]) == 0
    never = jax.device_get(run_totals({**per, "eval/solved": jnp.zeros(4, bool)}))
    assert not bool(never["run/solved"])
    assert int(never["run/switches_until_solved"]) == NOT_SOLVED == -1
    assert int(never["run/solved_iteration"]) == NOT_SOLVED
    assert np.isnan(until_solved_nan(never)) and until_solved_nan(solved_first) == 0.0
    # The paper's order (collect, train, evaluate): our evaluation 2 is its evaluation after collection 1.
    assert int(totals["run/paper_solved_index"]) == 1
    assert int(totals["run/paper_switches_until_solved"]) == 5
    assert int(totals["run/paper_switches_until_solved_flag_diff"]) == 4
    # Solved from the demonstrations: under the paper's order that is index 0, after collection 0.
    assert int(solved_first["run/paper_solved_index"]) == 0
    assert int(solved_first["run/paper_switches_until_solved"]) == 3
    assert int(solved_first["run/paper_switches_until_solved_flag_diff"]) == 2
    assert int(never["run/paper_solved_index"]) == NOT_SOLVED == int(never["run/paper_switches_until_solved"])
    # The whole run's cost to the expert: every active iteration's queries, and the demonstrations' calls.
    assert int(totals["run/expert_queries"]) == 165 and "run/demo_queries" not in totals
    stopped = jax.device_get(run_totals({**per, "data/demo_queries": jnp.full(4, 2000),
                                         "iteration/active": jnp.array([True, True, True, False])}))
    assert int(stopped["run/expert_queries"]) == 155 and int(stopped["run/demo_queries"]) == 2000


def test_flag_diff_leaves_out_a_take_over_at_t0():
    # Two collection episodes and one evaluation episode, 4 steps: hand-overs at t = 0 and t = 2, and at t = 1.
    switched = jnp.array([[True, False, True, False], [False, True, False, False], [True, False, False, False]])
    ones = jnp.ones((3, 4))
    m = jax.device_get(iteration_metrics(reward=ones, alive=ones, expert_acts=switched, switched=switched,
                                         failed=jnp.zeros((3, 4)), score=jnp.zeros((3, 4)), labels=switched,
                                         collect=np.array([True, True, False]), solved_reward=1.0))
    assert int(m["collect/switches"]) == 3 and int(m["collect/switches_flag_diff"]) == 2


# --- bad input -------------------------------------------------------------


def test_beta_minus_above_beta_plus(nav2d_tube):
    gate = TubeGate(tube=nav2d_tube)
    with pytest.raises(ValueError, match=r"beta_minus = 0.9 > beta_plus = 0.5.*allowed: beta_minus <= beta_plus"):
        gate.params(beta_minus=0.9, beta_plus=0.5)
    # A grid names the first bad entry.
    with pytest.raises(ValueError, match=r"beta_minus = 0.9 > beta_plus = 0.5\[1\]"):
        gate.params(beta_minus=jnp.array([0.1, 0.9]), beta_plus=jnp.array([0.5, 0.5]))


def test_negative_sigma():
    with pytest.raises(ValueError, match=r"sigma = -0.1; allowed: sigma >= 0"):
        LoopParams(sigma=-0.1)
    # Inside jit the pytree is rebuilt from tracers: nothing to check, nothing raised.
    assert float(jax.jit(lambda s: LoopParams(sigma=s).sigma)(jnp.float32(0.3))) == pytest.approx(0.3)


def test_run_refuses_bare_gate_params(state_tube_run):
    run, params, _ = state_tube_run
    with pytest.raises(TypeError, match="RunParams"):
        run(jax.random.PRNGKey(0), params.gate)


def test_tube_dimension_mismatch(nav2d, nav2d_expert):
    tube = ball_tube([0.0], [[0.0, 0.0, 0.0]], 1.0)
    with pytest.raises(ValueError, match=r"tube dimension 3 .*observation size 4.*allowed: 4 or 6"):
        make_run(nav2d, nav2d_expert, gate=TubeGate(tube=tube), config=CONFIG)


def test_expert_for_another_env(nav2d, pendulum_expert):
    with pytest.raises(ValueError, match=r"expert is for env 'inverted_pendulum' but the env is 'nav2d'"):
        make_run(nav2d, pendulum_expert, gate=DAggerGate(), config=CONFIG)


def test_expert_with_other_sizes(nav2d, pendulum_expert):
    # An expert that names no env is still checked by its sizes.
    anonymous = dataclasses.replace(pendulum_expert, metadata={})
    with pytest.raises(ValueError, match=r"obs_size 4 and action_size 1, but the env has obs_size 4 and action_size 2"):
        make_run(nav2d, anonymous, gate=DAggerGate(), config=dataclasses.replace(CONFIG, solved_reward=1.0))


def test_bc_with_empty_dataset(nav2d, nav2d_expert):
    with pytest.raises(ValueError, match=r"dataset is empty \(expert_episodes = 0\); allowed: expert_episodes >= 1"):
        make_run(nav2d, nav2d_expert, gate=BCGate(), config=CONFIG)


def test_bad_demos(nav2d, nav2d_expert):
    traj = Trajectory(obs=jnp.zeros((2, 5, 4)), action=jnp.zeros((2, 5, 2)), reward=jnp.zeros((2, 5)),
                      alive=jnp.ones((2, 5)), final_done=jnp.zeros(2))
    with pytest.raises(ValueError, match=r"demos.obs has shape \(5, 4\); expected \(N, T, 4\)"):
        make_run(nav2d, nav2d_expert, gate=BCGate(), config=CONFIG, demos=traj._replace(obs=traj.obs[0]))
    make_run(nav2d, nav2d_expert, gate=BCGate(), config=CONFIG, demos=traj)  # well-formed: accepted


def test_bad_config_values():
    with pytest.raises(ValueError, match=r"LoopConfig.iterations = 0; must be an int >= 1"):
        LoopConfig(iterations=0)
    with pytest.raises(ValueError, match=r"obs_normalizer = 'zscore'; allowed: none, demos, expert"):
        LoopConfig(obs_normalizer="zscore")
    with pytest.raises(ValueError, match=r"holdout_fraction = 0.0; allowed: 0 < holdout_fraction < 1"):
        LazyGate(holdout_fraction=0.0)


def test_stop_rule_masks_the_iterations_after_the_run_is_solved(nav2d, nav2d_expert, nav2d_tube, tube_metrics):
    full, _ = tube_metrics  # CONFIG keeps the default stop rule: 3 solved evaluations in a row, out of 4 iterations
    gate = TubeGate(tube=nav2d_tube)
    config = dataclasses.replace(CONFIG, stop_after_solved=1)
    stopped = jax.device_get(jax.jit(make_run(nav2d, nav2d_expert, gate=gate, config=config))(
        jax.random.PRNGKey(0), RunParams(gate=gate.params())))
    first = int(stopped["run/solved_iteration"])
    assert 0 <= first < 3, stopped["eval/reward"]
    active = np.asarray(stopped["iteration/active"])
    assert active.tolist() == [True] * (first + 1) + [False] * (3 - first)
    assert int(stopped["run/iterations_used"]) == first + 1
    # Masked iterations repeat the last active one: no training, no collection.
    for name in ("eval/reward", "data/size", "collect/expert_actions"):
        assert np.all(np.asarray(stopped[name])[first:] == np.asarray(stopped[name])[first]), name
    # Up to the stop, the run is the unstopped one, and the until-solved totals do not depend on the budget.
    for name in ("eval/reward", "collect/switches", "data/size"):
        np.testing.assert_allclose(stopped[name][: first + 1], full[name][: first + 1], rtol=1e-5, err_msg=name)
    for name in ("run/switches_until_solved", "run/expert_actions_until_solved", "run/solved_iteration"):
        assert int(stopped[name]) == int(full[name]), name
    assert float(stopped["run/final_eval_reward"]) == float(stopped["eval/reward"][first])
    with pytest.raises(ValueError, match="stop_after_solved = 0"):
        LoopConfig(stop_after_solved=0)


class NaNObservationAt(__import__("brax").envs.base.Wrapper):
    """Observations of the steps in `steps` (episode step counter) are NaN: a broken sensor."""

    def __init__(self, env, steps):
        super().__init__(env)
        self.bad = jnp.asarray(steps)

    def step(self, state, action):
        state = self.env.step(state, action)
        broken = jnp.any(state.info["steps"] == self.bad)
        return state.replace(obs=jnp.where(broken, jnp.nan, state.obs))


def test_nan_observations_hand_over_to_the_expert_and_are_counted(nav2d, nav2d_expert, nav2d_tube, tube_metrics):
    env = NaNObservationAt(nav2d, steps=[5, 6])
    gate = TubeGate(tube=nav2d_tube)
    config = dataclasses.replace(CONFIG, iterations=1, expert_episodes=1)
    m = jax.device_get(jax.jit(make_run(env, nav2d_expert, gate=gate, config=config))(
        jax.random.PRNGKey(0), RunParams(gate=gate.params())))
    # Both broken steps of the one collection episode: NaN doubt, the expert takes over, its NaN action is not executed.
    assert int(m["collect/nonfinite_obs"][0]) == 2 and int(m["collect/nonfinite_scores"][0]) == 2
    assert int(m["collect/nonfinite_actions"][0]) == 2 and int(m["collect/expert_actions"][0]) >= 2
    assert int(m["eval/nonfinite_obs"][0]) == 2 * CONFIG.eval_episodes
    assert bool(m["run/nonfinite"])
    # The demonstration's broken rows never reached the dataset: one would have made the novice (and its loss) NaN.
    assert np.isfinite(m["train/loss"]).all()
    assert np.isfinite(m["collect/reward"]).all() and np.isfinite(m["eval/reward"]).all()  # no NaN reached the physics
    # The control: the same gate, env and key without the broken sensor (the module's tube run, compiled already;
    # 4 iterations without demonstrations instead of 1 with one) counts nothing.
    clean = tube_metrics[0]
    assert not bool(clean["run/nonfinite"])
    for name in ("collect/nonfinite_obs", "collect/nonfinite_scores", "collect/nonfinite_actions",
                 "eval/nonfinite_obs"):
        assert np.all(np.asarray(clean[name]) == 0), name


def test_a_state_tube_compares_the_physical_state(tube_metrics, state_tube_run, nav2d_tube):
    """nav2d observes its physical state (px, py, vx, vy): the same tube read as a tube over the state (the
    gate then compares `StepContext.state`, not the observation) gives the same run."""
    run, hparams, gate = state_tube_run
    assert gate.needs_state and not TubeGate(tube=nav2d_tube).needs_state
    metrics = jax.device_get(run(jax.random.PRNGKey(0), hparams))
    expected = tube_metrics[0]
    for name in ("collect/switches", "collect/expert_actions", "eval/reward"):
        np.testing.assert_allclose(metrics[name], expected[name], rtol=1e-5, err_msg=name)


def test_the_gate_refuses_a_tube_of_another_space(nav2d, nav2d_expert):
    from tubedagger.loop import LoopSpec

    state_tube = ball_tube([0.0], [[0.0, 0.0, 0.0]], 1.0).replace(coordinates="state")
    with pytest.raises(ValueError, match=r"over 'state' of dimension 3, but this env's state has 4"):
        make_run(nav2d, nav2d_expert, gate=TubeGate(tube=state_tube), config=CONFIG)
    with pytest.raises(ValueError, match=r"physical state, but this driver gives the gate no physical state"):
        TubeGate(tube=state_tube).check(LoopSpec(obs_size=3, action_size=2))
    obs_tube = ball_tube([0.0], [[0.0] * 6], 1.0).replace(coordinates="observation")
    with pytest.raises(ValueError, match=r"over 'observation' of dimension 6, but this env's observation has 4"):
        make_run(nav2d, nav2d_expert, gate=TubeGate(tube=obs_tube), config=CONFIG)


def test_input_scaling_of_every_choice_hand_worked():
    from tubedagger.loop.novice import STD_FLOOR, input_scaling

    obs = jnp.array([[1.0, 5.0], [3.0, 5.0], [100.0, -7.0]])
    valid = jnp.array([True, True, False])  # the third row is not data
    mean, std = input_scaling("demos", obs, valid)
    np.testing.assert_allclose(mean, [2.0, 5.0])
    np.testing.assert_allclose(std, [1.0, STD_FLOOR])
    mean, std = input_scaling("demos", obs, jnp.zeros(3, bool))  # no demonstrations: the identity
    np.testing.assert_array_equal(mean, [0.0, 0.0])
    np.testing.assert_array_equal(std, [1.0, 1.0])
    mean, std = input_scaling("none", obs, valid)
    np.testing.assert_array_equal(mean, [0.0, 0.0])
    np.testing.assert_array_equal(std, [1.0, 1.0])
    mean, std = input_scaling("expert", obs, valid, (np.array([0.5, -0.5]), np.array([2.0, 0.0])))
    np.testing.assert_allclose(mean, [0.5, -0.5])
    np.testing.assert_allclose(std, [2.0, STD_FLOOR])
    # the default: no privileged input, measured best (BENCHMARKS-HISTORY.md)
    assert LoopConfig().obs_normalizer == "none"
