"""State functions (`host.state`): recorded states, recorded tubes over them, `--state-fn` and `--space state` on
the command line, bad states named. The driver's gate reading them: tests/host/test_driver.py."""

import gymnasium
import numpy as np
import pytest
from conftest import TOY_ID

from tubedagger.cli import main
from tubedagger.host.collect import collect_recordings
from tubedagger.host.toy import point_mass_expert, point_mass_state
from tubedagger.tube.io import load_tube
from tubedagger.tube.recorded import (RecordedTubeConfig, RecordingsError, load_recordings, make_recordings,
                                      recorded_tube, save_recordings)

TOY_STATE = "tubedagger.host.toy:point_mass_state"


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_recorded_states_are_the_toys_state_and_a_vector_env_records_the_same(toy_env, tmp_path):
    plain = collect_recordings(toy_env, point_mass_expert, episodes=5, seed=3, state_fn=TOY_STATE)
    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(TOY_ID)] * 3)  # 5 episodes: a padded chunk
    vector = collect_recordings(envs, point_mass_expert, episodes=5, seed=3, horizon=30, state_fn=point_mass_state)
    assert plain.state.shape == (5, 30, 2) and plain.state.dtype == np.float64
    np.testing.assert_array_equal(vector.state, plain.state)
    np.testing.assert_allclose(plain.state, plain.obs, atol=1e-6)  # the toy observes its whole state
    assert plain.metadata["state_fn"] == TOY_STATE and plain.metadata["state_size"] == 2
    back = load_recordings(save_recordings(plain, tmp_path / "rec.npz"))
    np.testing.assert_array_equal(back.state, plain.state)
    assert collect_recordings(toy_env, point_mass_expert, episodes=1).state is None  # no flag: no state


class BadAt:
    """A state function that answers the toy's state until call `call` (0-based), then `value`."""

    def __init__(self, call, value):
        self.call, self.value, self.calls = call, value, 0

    def __call__(self, env):
        self.calls += 1
        if self.calls - 1 == self.call:
            if isinstance(self.value, Exception):
                raise self.value
            return self.value
        return point_mass_state(env)


@pytest.mark.parametrize("value, words", [
    (np.array([0.1, np.nan]), r"returned \[0.1 nan\] in demonstration 0, step 3: state\[1\] = nan is not finite"),
    (np.zeros(3), r"returned \[0. 0. 0.\] in demonstration 0, step 3: 3 numbers, but its first answer had 2"),
    (np.zeros((2, 1)), r"returned \[\[0.\] \[0.\]\] in demonstration 0, step 3: an array of shape \(2, 1\)"),
    ("x", r"returned 'x' in demonstration 0, step 3: not an array of numbers"),
    (None, r"returned None in demonstration 0, step 3; .* \(did the function forget to return it\?\)"),
    (KeyError("qpos"), r"raised in demonstration 0, step 3: KeyError: 'qpos'"),
], ids=["nan", "size", "2-d", "text", "none", "raises"])
def test_a_bad_state_is_named_with_the_step_and_what_is_allowed(toy_env, value, words):
    with pytest.raises(ValueError, match=words) as error:
        collect_recordings(toy_env, point_mass_expert, episodes=1, state_fn=BadAt(3, value))
    if not isinstance(value, Exception):
        assert "allowed: a 1-D array of finite numbers of one fixed size" in str(error.value)
        assert "\n" not in str(error.value)


def test_mujoco_state_is_qpos_and_qvel_with_the_root_position_the_observation_leaves_out(toy_env):
    pytest.importorskip("mujoco")
    from tubedagger.host.experts import mujoco_state

    env = gymnasium.make("Hopper-v5")
    obs, _ = env.reset(seed=0)
    state = mujoco_state(env)
    data = env.unwrapped.data
    assert state.shape == (data.qpos.size + data.qvel.size,) == (12,) and state.dtype == np.float64
    np.testing.assert_allclose(state[1:], obs)  # Hopper observes qpos[1:], qvel: the root x is the state's alone
    env.step(env.action_space.sample())
    assert not np.array_equal(mujoco_state(env), state)  # a copy, not a view of data.qpos
    with pytest.raises(ValueError, match="mujoco_state needs a MuJoCo Gymnasium env .* got PointMass"):
        mujoco_state(toy_env)


def test_a_recorded_tube_over_the_state_says_so_in_its_coordinates_metadata_and_claim(tmp_path):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(70, 6, 2))
    state = np.concatenate([obs, rng.normal(size=(70, 6, 1))], axis=-1)  # 3 numbers: not the observation
    rec = make_recordings(obs=obs, state=state, metadata={"state_fn": "my_states:fn"})
    tube, meta = recorded_tube(rec, RecordedTubeConfig(space="state"))
    assert tube.coordinates == "state" and tube.dim == 3
    assert meta["coordinates"] == "state" and meta["state_fn"] == "my_states:fn" and meta["state_dim"] == 3
    assert "a tube over the physical states" in meta["claim"]
    obs_tube, obs_meta = recorded_tube(rec)
    assert obs_tube.coordinates == "observation" and "a tube over the observations" in obs_meta["claim"]
    from tubedagger.tube.io import save_tube

    save_tube(tube, tmp_path / "tube.npz", meta)
    assert load_tube(tmp_path / "tube.npz")[0].coordinates == "state"
    with pytest.raises(ValueError, match="with_action = True; allowed: False with space 'state'"):
        RecordedTubeConfig(space="state", with_action=True)
    with pytest.raises(RecordingsError, match="needs a 'state' array .* --state-fn"):
        recorded_tube(make_recordings(obs=obs), RecordedTubeConfig(space="state"))
    with pytest.raises(RecordingsError, match=r"array 'state' has shape \(70, 5, 3\); expected \(N, T, n\)"):
        make_recordings(obs=obs, state=state[:, :5])
    with pytest.raises(RecordingsError, match="array 'state' has NaN or inf at live steps"):
        make_recordings(obs=obs, state=np.full_like(state, np.nan))


def test_host_tube_over_the_state_of_recordings_without_states_warns_and_builds_the_obs_tube(tmp_path, capsys):
    rec = make_recordings(obs=np.random.default_rng(1).normal(size=(70, 6, 2)))  # an old file: no state array
    save_recordings(rec, tmp_path / "rec.npz")
    code, out, err = run(capsys, "host-tube", tmp_path / "rec.npz", tmp_path / "tube.npz", "--space", "state")
    warnings = [line for line in err.splitlines() if line.startswith("tubedagger: warning:")]
    assert code == 0 and len(warnings) == 1, err
    assert "holds no states, so the tube is over the observations" in warnings[0] and "--state-fn" in warnings[0]
    tube, meta = load_tube(tmp_path / "tube.npz")
    assert tube.coordinates == "observation" and meta["coordinates"] == "obs" and "over obs" in out


def test_collect_a_state_tube_and_run_with_it_given_the_state_function(tmp_path, capsys):
    rec, tube, out = tmp_path / "rec.npz", tmp_path / "tube.npz", tmp_path / "run"
    code, text, _ = run(capsys, "host-collect", TOY_ID, rec, "--expert", "tubedagger.host.toy:point_mass_expert",
                        "--episodes", "70", "--action-noise", "0.1", "--state-fn", TOY_STATE)
    assert code == 0 and "70 episodes of up to 30 steps, states of size 2" in text
    code, text, _ = run(capsys, "host-tube", rec, tube, "--space", "state")
    assert code == 0 and "over state" in text and "a tube over the physical states" in text
    loaded, meta = load_tube(tube)
    assert loaded.coordinates == "state" and meta["state_fn"] == TOY_STATE
    argv = ["host-run", TOY_ID, out, "--expert", "tubedagger.host.toy:point_mass_expert", "--tube", tube,
            "--iterations", "1", "--eval-episodes", "1", "--expert-episodes", "1", "--train-steps", "10",
            "--obs-normalizer", "none", "--no-report"]
    code, _, err = run(capsys, *argv)
    assert code == 2 and "pass --state-fn MODULE:CALLABLE" in err and "Traceback" not in err
    assert not out.exists()  # refused before the run folder is made
    code, _, err = run(capsys, *argv, "--state-fn", "no_such_module_xyz:f")
    assert code == 2 and "state function 'no_such_module_xyz:f': module 'no_such_module_xyz' does not import" in err
    assert not out.exists()
    code, text, err = run(capsys, *argv, "--state-fn", TOY_STATE)
    assert code == 0 and "1 run in" in text, err
    import pandas as pd

    rows = pd.concat(pd.read_parquet(p) for p in (out / "results").glob("*.parquet"))
    assert set(rows["variant"]) == {"state"} and rows["collect/steps"].sum() > 0
