"""The host driver on the tiny point-mass env: who is asked when, the same metrics, no recompiles, resume."""

import gymnasium
import numpy as np
import pytest
from conftest import TOY_ID, CountingExpert, small_config

from tubedagger.host.collect import collect_recordings
from tubedagger.host.driver import HostDriver
from tubedagger.host.callable_expert import ExpertError
from tubedagger.host.toy import point_mass_expert
from tubedagger.loop import RunParams, get_algorithm
from tubedagger.tube.recorded import RecordedTubeConfig, recorded_tube


@pytest.fixture(scope="module")
def toy_tube():
    env = gymnasium.make(TOY_ID)
    rec = collect_recordings(env, point_mass_expert, episodes=80, seed=1, action_noise=0.1)
    return recorded_tube(rec, RecordedTubeConfig())[0]


def never_called(env):
    """A state function that an obs tube's gate must never call (it costs a host call per step)."""
    raise AssertionError("a gate that does not read the state called the state function")


@pytest.fixture(scope="module")
def tube_driver(toy_tube):
    """A TubeDAgger driver and its counting expert (one compile for the tests that share it); its obs tube's
    gate is given a state function it must never call."""
    expert = CountingExpert()
    gate = get_algorithm("tube").make_gate(tube=toy_tube)
    return HostDriver(gymnasium.make(TOY_ID), expert, gate=gate, config=small_config(), state_fn=never_called), expert


TUBE_PARAMS = RunParams(gate=get_algorithm("tube").params(beta_minus=0.3, beta_plus=0.6))


@pytest.fixture(scope="module")
def tube_run(tube_driver):
    driver, expert = tube_driver
    expert.calls = 0
    metrics = driver.run(0, TUBE_PARAMS)
    return metrics, expert.calls


def test_a_non_oracle_gate_asks_the_expert_only_where_it_acts(tube_driver, tube_run):
    driver, _ = tube_driver
    metrics, calls = tube_run
    np.testing.assert_array_equal(metrics["collect/expert_queries"], metrics["collect/expert_actions"])
    assert 0 < metrics["collect/expert_actions"].sum() < metrics["collect/steps"].sum()
    # Every call is a demonstration step or a collection step where the expert acted: none in evaluation.
    assert calls == int(metrics["data/demo_queries"][0]) + int(metrics["collect/expert_queries"].sum())
    assert metrics["data/demo_queries"][0] == 30  # one demonstration of 30 steps
    assert driver.functions.traces == {"step": 1, "keys": 1}  # one compile for every step of every episode
    assert metrics["run/expert_queries_until_solved"] == -1 and not metrics["run/solved"]


def test_an_oracle_gate_asks_the_expert_at_every_live_collection_step():
    expert = CountingExpert()
    entry = get_algorithm("distance")
    driver = HostDriver(gymnasium.make(TOY_ID), expert, gate=entry.make_gate(), config=small_config(iterations=2))
    metrics = driver.run(0, RunParams(gate=entry.params()))
    np.testing.assert_array_equal(metrics["collect/expert_queries"], metrics["collect/steps"])
    assert (metrics["collect/expert_actions"] < metrics["collect/expert_queries"]).any()
    assert expert.calls == 30 + int(metrics["collect/expert_queries"].sum())


def test_an_expert_that_raises_stops_the_run_and_the_rerun_resumes_to_the_same_result(tube_driver, tube_run,
                                                                                      tmp_path):
    driver, expert = tube_driver
    metrics, calls = tube_run
    progress = tmp_path / "cell.progress.npz"
    expert.calls = 0
    expert.fail_at = 30 + int(metrics["collect/expert_queries"][0]) + 2  # in iteration 1's collection
    with pytest.raises(ExpertError, match=r"the expert raised at episode 0, step \d+: RuntimeError: the operator"):
        driver.run(0, TUBE_PARAMS, progress_path=progress, run_id="cell")
    assert progress.is_file()
    from tubedagger.host.progress_file import load_progress

    assert load_progress(progress, run_id="cell")["meta"]["iteration"] == 1  # iteration 0 is kept
    with pytest.raises(ValueError, match="progress of run 'cell', not of 'other'"):
        load_progress(progress, run_id="other")
    expert.calls, expert.fail_at = 0, None
    resumed = driver.run(0, TUBE_PARAMS, progress_path=progress, run_id="cell")
    for name in ("eval/reward", "collect/expert_queries", "collect/switches", "data/size", "train/loss"):
        np.testing.assert_array_equal(resumed[name], metrics[name], err_msg=name)
    # Neither the demonstration nor iteration 0 was asked again.
    assert expert.calls == calls - 30 - int(metrics["collect/expert_queries"][0])


def test_the_kept_novice_is_the_best_or_final_one_and_survives_a_resume(tube_driver, tube_run, tmp_path):
    import jax

    driver, expert = tube_driver
    metrics, _ = tube_run
    final = driver.run(0, TUBE_PARAMS, keep_novice="final")
    best = driver.run(0, TUBE_PARAMS, keep_novice="best")
    for name in ("eval/reward", "collect/switches", "data/size"):  # keeping a novice changes nothing else
        np.testing.assert_array_equal(best[name], metrics[name], err_msg=name)
    leaves = lambda kept: [np.asarray(x) for x in jax.tree_util.tree_leaves(kept["params"])]  # noqa: E731
    first_best = int(np.argmax(metrics["eval/reward"]))
    same = all(np.array_equal(a, b) for a, b in zip(leaves(best["novice"]), leaves(final["novice"])))
    assert same == (first_best == len(metrics["eval/reward"]) - 1)
    assert np.shape(leaves(best["novice"])[0])[0] == 1 and best["novice"]["obs_mean"].shape == (driver.spec.obs_size,)
    # Interrupted in iteration 1's collection and resumed: the same best novice.
    progress = tmp_path / "keep.progress.npz"
    expert.calls, expert.fail_at = 0, 30 + int(metrics["collect/expert_queries"][0]) + 2
    with pytest.raises(ExpertError):
        driver.run(0, TUBE_PARAMS, progress_path=progress, run_id="keep", keep_novice="best")
    expert.fail_at = None
    resumed = driver.run(0, TUBE_PARAMS, progress_path=progress, run_id="keep", keep_novice="best")
    for a, b in zip(leaves(resumed["novice"]), leaves(best["novice"])):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="keep_novice = 'first'; allowed: None, final, best"):
        driver.run(0, TUBE_PARAMS, keep_novice="first")


def test_a_vector_env_runs_the_same_episodes_as_a_plain_env(toy_tube, tube_run):
    metrics, _ = tube_run
    expert = CountingExpert()
    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(TOY_ID)] * 2)
    driver = HostDriver(envs, expert, gate=get_algorithm("tube").make_gate(tube=toy_tube), config=small_config())
    vector = driver.run(0, TUBE_PARAMS)
    np.testing.assert_allclose(vector["eval/reward"], metrics["eval/reward"], atol=1e-3)
    np.testing.assert_array_equal(vector["collect/steps"], metrics["collect/steps"])
    assert expert.calls == 30 + int(vector["collect/expert_queries"].sum())


def test_bad_experts_and_envs_are_refused_with_the_reason(toy_tube):
    entry = get_algorithm("bc")
    wrong_shape = HostDriver(gymnasium.make(TOY_ID), lambda obs: np.zeros(3), gate=entry.make_gate(),
                             config=small_config(iterations=1))
    with pytest.raises(ExpertError, match=r"shape \(3,\) in demonstration 0, step 0; the env.s action space has shape \(1,\)"):
        wrong_shape.run(0, RunParams(gate=entry.params()))
    with pytest.raises(ValueError, match="discrete: not supported"):
        HostDriver(gymnasium.make("CartPole-v1"), lambda obs: 0, gate=entry.make_gate(), config=small_config())
    with pytest.raises(ValueError, match=r"action_low/high = \(-3.0, 3.0\)"):
        HostDriver(gymnasium.make(TOY_ID), point_mass_expert, gate=entry.make_gate(),
                   config=small_config(action_low=-3.0, action_high=3.0))
    with pytest.raises(ValueError, match="the tube is over 'observation' of dimension 2, but this env's observation has 3"):
        gate = get_algorithm("tube").make_gate(tube=toy_tube)
        HostDriver(gymnasium.make("Pendulum-v1"), lambda obs: np.zeros(1), gate=gate, config=small_config())


def test_recorded_demonstrations_seed_the_dataset_without_asking_the_expert(toy_env):
    from tubedagger.host.driver import Demos

    rec = collect_recordings(toy_env, point_mass_expert, episodes=3, seed=2)
    expert = CountingExpert()
    entry = get_algorithm("bc")
    driver = HostDriver(gymnasium.make(TOY_ID), expert, gate=entry.make_gate(), config=small_config(iterations=2),
                        demos=Demos(obs=rec.obs, actions=rec.actions, alive=rec.alive))
    metrics = driver.run(0, RunParams(gate=entry.params()))
    assert expert.calls == 0  # BC learns from the recordings alone: the expert is never asked
    np.testing.assert_array_equal(metrics["data/size"], int(rec.alive.sum()))
    np.testing.assert_array_equal(metrics["data/demo_queries"], 0)
    with pytest.raises(ValueError, match=r"demos.actions has shape \(3, 30, 2\); expected \(3, 30, 1\)"):
        HostDriver(gymnasium.make(TOY_ID), expert, gate=entry.make_gate(), config=small_config(),
                   demos=Demos(obs=rec.obs, actions=np.zeros((3, 30, 2)), alive=rec.alive))


class NaNObservationAt(gymnasium.Wrapper):
    """The toy env with NaN observations at the given steps of every episode (a sensor dropout)."""

    def __init__(self, env, steps):
        super().__init__(env)
        self.bad, self.t = set(steps), 0

    def reset(self, **kwargs):
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        return (np.full_like(obs, np.nan) if self.t in self.bad else obs), reward, terminated, truncated, info


def test_nan_observations_never_reach_the_host_drivers_dataset(toy_tube):
    """The compiled loop's guarantee (tests/loop/test_run.py), for the host driver: broken rows of the
    demonstrations and of the collected episodes are counted and left out of the dataset, so training and
    the novice stay finite."""
    env = NaNObservationAt(gymnasium.make(TOY_ID), steps=[5, 6])
    gate = get_algorithm("tube").make_gate(tube=toy_tube)

    def robust(obs):  # a host expert's NaN answer is an ExpertError (its answers are checked): this one holds
        return point_mass_expert(obs) if np.isfinite(obs).all() else np.zeros(1)

    driver = HostDriver(env, robust, gate=gate, config=small_config(iterations=2))
    m = driver.run(0, TUBE_PARAMS)
    assert int(np.sum(m["collect/nonfinite_obs"])) >= 2 and int(np.sum(m["eval/nonfinite_obs"])) >= 2
    assert bool(m["run/nonfinite"])
    assert np.isfinite(m["train/loss"]).all() and np.isfinite(m["eval/reward"]).all()
    assert np.isfinite(m["collect/reward"]).all()
    # The one 30-step demonstration had 2 broken rows: 28 entered the dataset, then only the labelled rows.
    assert int(m["data/size"][0]) - int(m["collect/labels"][0]) == 30 - 2


# -- tubes over the physical state (`host.state`) -------------------------------------------------------------


class SwappedState:
    """A state function: the toy's internal state as (v, x), counting its calls. The swap makes the state's
    layout differ from the observation's, so a gate that compared the observation would score otherwise."""

    def __init__(self):
        self.calls = 0

    def __call__(self, env):
        self.calls += 1
        x, v = env.unwrapped.state
        return np.array([v, x])


@pytest.fixture(scope="module")
def toy_state_tube():
    """The tube of `toy_tube`'s recordings (same seed and noise), over the swapped state."""
    env = gymnasium.make(TOY_ID)
    rec = collect_recordings(env, point_mass_expert, episodes=80, seed=1, action_noise=0.1, state_fn=SwappedState())
    tube, meta = recorded_tube(rec, RecordedTubeConfig(space="state"))
    assert tube.coordinates == "state" and meta["coordinates"] == "state"
    return tube


def test_a_state_tube_gate_reads_each_steps_state_and_decides_as_the_obs_tube_gate(toy_state_tube, tube_run):
    """The same recordings over the state (x, v) swapped: the same ellipsoids up to the swap, so with the state
    of the very step the gate scores, every decision and metric is the obs tube's. The state function is
    called once per sub-env to learn the size, then at the live collection steps only (never in evaluation)."""
    metrics, _ = tube_run
    state_fn = SwappedState()
    gate = get_algorithm("tube").make_gate(tube=toy_state_tube)
    assert gate.needs_state
    driver = HostDriver(gymnasium.make(TOY_ID), CountingExpert(), gate=gate, config=small_config(), state_fn=state_fn)
    assert driver.spec.state_size == 2 and state_fn.calls == 1
    state = driver.run(0, TUBE_PARAMS)
    for name in ("collect/expert_actions", "collect/switches", "collect/steps", "data/size"):
        np.testing.assert_array_equal(state[name], metrics[name], err_msg=name)
    np.testing.assert_allclose(state["eval/reward"], metrics["eval/reward"], rtol=1e-5)
    np.testing.assert_allclose(state["collect/score_mean"], metrics["collect/score_mean"], rtol=1e-4)
    assert state_fn.calls == 1 + int(metrics["collect/steps"].sum())


def test_a_vector_env_gives_the_state_tube_gate_each_sub_envs_state(toy_state_tube, tube_run):
    metrics, _ = tube_run
    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(TOY_ID)] * 2)
    driver = HostDriver(envs, CountingExpert(), gate=get_algorithm("tube").make_gate(tube=toy_state_tube),
                        config=small_config(), state_fn=SwappedState())
    vector = driver.run(0, TUBE_PARAMS)
    np.testing.assert_array_equal(vector["collect/expert_actions"], metrics["collect/expert_actions"])
    np.testing.assert_allclose(vector["eval/reward"], metrics["eval/reward"], atol=1e-3)


def test_a_state_tube_needs_a_state_function_of_its_size_and_other_gates_never_call_one(toy_tube, toy_state_tube):
    gate = get_algorithm("tube").make_gate(tube=toy_state_tube)
    with pytest.raises(ValueError, match=r"the tube is over the env's physical state .* pass --state-fn MODULE:CALLABLE"):
        HostDriver(gymnasium.make(TOY_ID), point_mass_expert, gate=gate, config=small_config())
    with pytest.raises(ValueError, match="the tube is over 'state' of dimension 2, but this env's state has 3"):
        HostDriver(gymnasium.make(TOY_ID), point_mass_expert, gate=gate, config=small_config(),
                   state_fn=lambda env: np.zeros(3))
    with pytest.raises(ValueError, match=r"returned \[nan nan\] after reset\(seed=0\) of env 0 .*state\[0\] = nan"):
        HostDriver(gymnasium.make(TOY_ID), point_mass_expert, gate=gate, config=small_config(),
                   state_fn=lambda env: np.full(2, np.nan))
    # The obs tube's driver (`tube_driver`, whose runs the tests above compare with) holds `never_called`.
    obs_gate = HostDriver(gymnasium.make(TOY_ID), point_mass_expert,
                          gate=get_algorithm("tube").make_gate(tube=toy_tube), config=small_config(),
                          state_fn=never_called)
    assert obs_gate.rollout.state is None and obs_gate.spec.state_size is None


def test_a_progress_file_of_format_1_resumes_with_its_rows_origins_unknown():
    """Format 1 saved the dataset without its rows' origins (who acted, iteration, episode, step, reward): its
    carry still restores, those fields marked unknown; a format 2 file must have them."""
    from tubedagger.host.progress_file import from_bytes, to_bytes
    from tubedagger.loop import buffer_add, buffer_init

    buffer = buffer_add(buffer_init(capacity=3, obs_size=2, action_size=1), np.ones((2, 2)), np.ones((2, 1)),
                        np.ones(2, bool))
    old = {"buffer": {name: getattr(buffer, name) for name in ("obs", "action", "holdout", "size", "dropped")}}
    restored = from_bytes({"buffer": buffer}, to_bytes(old), version=1)["buffer"]
    np.testing.assert_array_equal(restored.obs, buffer.obs)
    assert int(restored.size) == 2 and (np.asarray(restored.iteration) == -1).all()
    assert np.isnan(np.asarray(restored.reward)).all() and not np.asarray(restored.expert_acted).any()
    with pytest.raises(ValueError):
        from_bytes({"buffer": buffer}, to_bytes(old))
