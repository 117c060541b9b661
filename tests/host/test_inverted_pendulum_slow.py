"""Gymnasium's InvertedPendulum-v5 end to end (slow): the experts' returns there, and the worked example of docs/gymnasium.md."""

import os

import gymnasium
import numpy as np
import pytest

pytestmark = pytest.mark.slow

ENV_ID = "InvertedPendulum-v5"


def returns(env, expert, seeds):
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total = 0.0
        while True:
            obs, reward, terminated, truncated, _ = env.step(expert(obs))
            total += reward
            if terminated or truncated:
                break
        out.append(total)
    return np.array(out)


def test_the_lqr_expert_balances_the_pendulum_for_the_whole_episode():
    from tubedagger.host.experts import lqr_inverted_pendulum

    env = gymnasium.make(ENV_ID)
    expert = lqr_inverted_pendulum(env)
    assert expert.closed_loop_radius < 1.0
    np.testing.assert_array_equal(returns(env, expert, range(10)), 1000.0)


def test_the_shipped_brax_expert_transfers_observations_and_actions_but_not_the_integrator():
    """Same MJCF model, same observation order, actions scaled [-1, 1] -> [-3, 3]: one step from the same state
    agrees with Brax; the closed loop does not hold up under Gymnasium's RK4 integrator, and does under Euler."""
    import jax
    import jax.numpy as jnp

    from tubedagger.envs import make_env
    from tubedagger.host.experts import brax_inverted_pendulum

    env = gymnasium.make(ENV_ID)
    expert = brax_inverted_pendulum(env)
    brax_env = make_env("inverted_pendulum")
    state = brax_env.reset(jax.random.PRNGKey(0))
    obs = np.asarray(state.obs, np.float64)
    env.reset(seed=0)
    env.unwrapped.set_state(obs[:2], obs[2:])
    unit = np.asarray(expert._act(obs.astype(np.float32)))
    gym_obs, *_ = env.step(expert(obs))
    brax_obs = np.asarray(brax_env.step(state, jnp.asarray(unit)).obs)
    np.testing.assert_allclose(gym_obs, brax_obs, atol=5e-3)
    stock = returns(env, expert, range(5))
    assert stock.max() < 200, stock  # measured: 32, 44, 56, 59, 58
    xml = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", "inverted_pendulum.xml")
    euler = gymnasium.make(ENV_ID, xml_file=_euler_copy(xml))
    np.testing.assert_array_equal(returns(euler, brax_inverted_pendulum(euler), range(3)), 1000.0)


def _euler_copy(xml: str) -> str:
    import tempfile

    text = open(xml).read().replace('integrator="RK4"', 'integrator="Euler"')
    handle = tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False)
    handle.write(text)
    handle.close()
    return handle.name


def test_the_readme_example_runs_tubedagger_and_baselines_on_inverted_pendulum(tmp_path, capsys):
    """The worked example of docs/gymnasium.md, smaller: 2 algorithms beside TubeDAgger, one seed, 5 iterations."""
    import pandas as pd

    from tubedagger.cli import main

    expert = "tubedagger.host.experts:lqr_inverted_pendulum"
    rec, tube, out = tmp_path / "rec.npz", tmp_path / "tube.npz", tmp_path / "run"
    assert main(["host-collect", ENV_ID, str(rec), "--expert", expert, "--episodes", "100",
                 "--action-noise", "0.1"]) == 0
    assert main(["host-tube", str(rec), str(tube)]) == 0
    assert main(["host-run", ENV_ID, str(out), "--expert", expert, "--tube", str(tube), "--algorithms", "tube",
                 "distance", "bc", "--iterations", "5", "--obs-normalizer", "none"]) == 0
    rows = pd.concat(pd.read_parquet(p) for p in (out / "results").glob("*.parquet"))
    last = rows.groupby("algorithm").last()
    assert last.loc["tube", "run/solved"] == 1.0
    # The oracle is asked at every collection step; TubeDAgger only where it acts.
    assert last.loc["tube", "run/expert_queries_until_solved"] < last.loc["distance", "run/expert_queries_until_solved"] \
        or last.loc["distance", "run/solved"] == 0
    assert (out / "report" / "report.md").is_file()
