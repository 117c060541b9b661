"""`--expert sb3:PATH.zip [--vecnormalize PATH.pkl]`: Stable-Baselines3 models as host experts, on the toy env.

PPO models are trained here for 2048 steps (with and without VecNormalize); the other algorithms' zips are
saved untrained (their class and `predict` are what is tested, not their skill).
"""

import zipfile

import gymnasium
import numpy as np
import pandas as pd
import pytest
from conftest import TOY_ID, assert_refused_in_one_line

from tubedagger.cli import main

sb3 = pytest.importorskip("stable_baselines3")  # in the test extra: skipped only on an install without it
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from tubedagger.host.callable_expert import load_expert_callable  # noqa: E402
from tubedagger.host.sb3_expert import SB3Expert  # noqa: E402

SMALL = ["--iterations", "2", "--eval-episodes", "2", "--expert-episodes", "1", "--train-steps", "20"]
PPO_OPTIONS = dict(n_steps=512, batch_size=128, n_epochs=2, policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu")


class Boxes(gymnasium.Env):
    """An env of given Box spaces (never stepped): models whose spaces differ from the toy env's."""

    def __init__(self, obs_size=2, low=-2.0, high=2.0, action_size=1):
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (obs_size,), np.float32)
        self.action_space = gymnasium.spaces.Box(low, high, (action_size,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """{name: path}: trained PPO (plain, and in VecNormalize with its pickle), untrained SAC/TD3/A2C/DDPG, and
    untrained models of the wrong spaces or a disallowed algorithm. torch runs on one thread meanwhile: two
    threads on two busy cores trained SAC ten times slower here (docs/experts.md)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("sb3")
    paths = {}
    ppo = sb3.PPO("MlpPolicy", gymnasium.make(TOY_ID), **PPO_OPTIONS)
    ppo.learn(2048)
    ppo.save(paths.setdefault("ppo", folder / "ppo.zip"))
    venv = VecNormalize(DummyVecEnv([lambda: gymnasium.make(TOY_ID)]))
    normed = sb3.PPO("MlpPolicy", venv, **PPO_OPTIONS)
    normed.learn(2048)
    normed.save(paths.setdefault("ppo_vn", folder / "ppo_vn.zip"))
    venv.save(paths.setdefault("vn", folder / "vn.pkl"))
    assert np.abs(venv.obs_rms.mean).max() > 1e-3 and np.abs(venv.obs_rms.var - 1).max() > 0.1  # not the identity
    for name in ("SAC", "TD3", "A2C", "DDPG"):
        getattr(sb3, name)("MlpPolicy", gymnasium.make(TOY_ID), policy_kwargs=dict(net_arch=[8]), seed=0,
                           device="cpu").save(paths.setdefault(name, folder / f"{name}.zip"))
    for name, env in (("obs3", Boxes(obs_size=3)), ("act2", Boxes(action_size=2)), ("unit", Boxes(low=-1, high=1))):
        sb3.PPO("MlpPolicy", env, device="cpu").save(paths.setdefault(name, folder / f"{name}.zip"))
    sb3.DQN("MlpPolicy", gymnasium.make("CartPole-v1"), device="cpu").save(paths.setdefault("dqn", folder / "dqn.zip"))
    other = VecNormalize(DummyVecEnv([lambda: Boxes(obs_size=3)]))
    other.save(paths.setdefault("vn3", folder / "vn3.pkl"))
    (folder / "text.zip").write_text("not a zip")
    paths["text"] = folder / "text.zip"
    with zipfile.ZipFile(paths.setdefault("other_zip", folder / "other.zip"), "w") as archive:
        archive.writestr("readme.txt", "a zip, but no model")
    (folder / "text.pkl").write_text("not a pickle")
    paths["text_pkl"] = folder / "text.pkl"
    yield paths
    torch.set_num_threads(threads)


def _observations(n=64):
    """(n, 2) toy observations around and beyond its reset box."""
    return np.random.default_rng(0).uniform([-2.5, -1.5], [2.5, 1.5], (n, 2))


@pytest.mark.parametrize("name, algorithm", [("ppo", "PPO"), ("SAC", "SAC"), ("TD3", "TD3"), ("A2C", "A2C"),
                                             ("DDPG", "DDPG")])
def test_the_expert_is_the_models_deterministic_predict_in_env_units(models, name, algorithm):
    env = gymnasium.make(TOY_ID)
    expert = load_expert_callable(f"sb3:{models[name]}", env)
    assert isinstance(expert, SB3Expert) and expert.algorithm == algorithm
    model = getattr(sb3, algorithm).load(models[name], device="cpu")
    answers = np.array([expert(obs) for obs in _observations()])
    wanted = np.array([model.predict(obs, deterministic=True)[0] for obs in _observations()])
    np.testing.assert_allclose(answers, wanted, rtol=1e-6, atol=1e-7)
    assert answers.shape == (64, 1) and np.all(np.abs(answers) <= 2.0)  # the toy's Box(-2, 2)
    assert not hasattr(expert, "obs_mean")  # no statistics without VecNormalize


def test_vecnormalize_normalises_the_observations_as_sb3_does(models):
    env = gymnasium.make(TOY_ID)
    expert = load_expert_callable(f"sb3:{models['ppo_vn']}", env, vecnormalize=models["vn"])
    model = sb3.PPO.load(models["ppo_vn"], device="cpu")
    stats = VecNormalize.load(str(models["vn"]), DummyVecEnv([lambda: gymnasium.make(TOY_ID)]))
    obs = _observations()
    answers = np.array([expert(o) for o in obs])
    wanted = np.array([model.predict(stats.normalize_obs(o), deterministic=True)[0] for o in obs])
    np.testing.assert_allclose(answers, wanted, rtol=1e-6, atol=1e-7)
    raw = np.array([model.predict(o.astype(np.float32), deterministic=True)[0] for o in obs])
    assert np.abs(answers - raw).max() > 1e-3  # the normalisation matters for this model
    # The formula, written out: clip((obs - mean) / sqrt(var + eps), ±clip_obs).
    by_hand = np.clip((obs - stats.obs_rms.mean) / np.sqrt(stats.obs_rms.var + stats.epsilon), -stats.clip_obs,
                      stats.clip_obs)
    np.testing.assert_allclose(expert.vecnormalize.normalize_obs(obs), by_hand, rtol=1e-6)
    np.testing.assert_allclose(expert.obs_mean, stats.obs_rms.mean, rtol=1e-6)
    np.testing.assert_allclose(expert.obs_std, np.sqrt(stats.obs_rms.var + stats.epsilon), rtol=1e-6)


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_host_run_collect_and_play_take_an_sb3_expert_and_count_its_calls(models, tmp_path, capsys, monkeypatch):
    calls = []
    answer = SB3Expert.__call__
    monkeypatch.setattr(SB3Expert, "__call__", lambda self, obs: calls.append(1) or answer(self, obs))
    expert = ["--expert", f"sb3:{models['ppo_vn']}", "--vecnormalize", models["vn"]]
    out = tmp_path / "run"
    code, text, err = run(capsys, "host-run", TOY_ID, out, *expert, "--algorithms", "dagger", *SMALL,
                          "--obs-normalizer", "expert", "--no-report")
    assert code == 0, err
    assert "1 run in" in text
    rows = pd.concat(pd.read_parquet(p) for p in (out / "results").glob("*.parquet"))
    last = rows.sort_values("iteration").iloc[-1]
    assert last["run/demo_queries"] == 30 and last["run/expert_queries"] > 0  # one 30-step demonstration
    assert len(calls) == last["run/demo_queries"] + last["run/expert_queries"]  # every call counted, no other
    code, text, err = run(capsys, "host-collect", TOY_ID, tmp_path / "rec.npz", *expert, "--episodes", "3")
    assert code == 0 and "3 episodes" in text, err
    code, text, err = run(capsys, "play", f"sb3:{models['ppo']}", "--env", TOY_ID, "--episodes", "2")
    assert code == 0 and "return" in text, err


@pytest.mark.parametrize("argv, words", [
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{dir}/missing.zip", "--algorithms", "bc"],
     "expert 'sb3:{dir}/missing.zip': no such file '{dir}/missing.zip'; allowed: sb3:PATH.zip"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{text}", "--algorithms", "bc"], "{text} is not a zip file"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{other_zip}", "--algorithms", "bc"],
     "{other_zip} is not a Stable-Baselines3 model (it has no 'data' entry)"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{dqn}", "--algorithms", "bc"],
     "holds a model of policy class DQNPolicy, which none of the allowed algorithms uses; allowed: PPO, A2C, SAC"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{obs3}", "--algorithms", "bc"],
     "takes observations Box(-inf, inf, (3,), float32), but the env's have shape (2,)"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{act2}", "--algorithms", "bc"],
     "answers actions Box(-2.0, 2.0, (2,), float32), but the env's have shape (1,)"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{unit}", "--algorithms", "bc"],
     "answers actions in [[-1.0], [1.0]], but the env's bounds are [[-2.0], [2.0]]"),
    (["host-run", TOY_ID, "OUT", "--expert", "tubedagger.host.toy:point_mass_expert", "--vecnormalize", "{vn}",
      "--algorithms", "bc"], "--vecnormalize {vn} given with expert 'tubedagger.host.toy:point_mass_expert'; "
                             "allowed only with a Stable-Baselines3 model, sb3:PATH.zip"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{ppo_vn}", "--vecnormalize", "{vn3}", "--algorithms", "bc"],
     "--vecnormalize {vn3} holds observation statistics of shape (3,), but the env's observations have shape (2,)"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{ppo_vn}", "--vecnormalize", "{dir}/missing.pkl",
      "--algorithms", "bc"], "--vecnormalize {dir}/missing.pkl: no such file"),
    (["host-run", TOY_ID, "OUT", "--expert", "sb3:{ppo_vn}", "--vecnormalize", "{text_pkl}", "--algorithms", "bc"],
     "--vecnormalize {text_pkl}: cannot unpickle it"),
    (["host-collect", TOY_ID, "OUT.npz", "--expert", "sb3:{obs3}"], "takes observations"),
    (["play", "sb3:{dir}/missing.zip", "--env", TOY_ID], "no such file"),
    (["play", "nav2d", "--vecnormalize", "{vn}"], "allowed only with a Stable-Baselines3 model"),
], ids=lambda v: " ".join(v)[:60] if isinstance(v, list) else None)
def test_bad_sb3_input_is_one_line_exit_2_naming_it(models, tmp_path, capsys, argv, words):
    def filled(text):
        text = text.replace("OUT", str(tmp_path / "out")).replace("{dir}", str(models["ppo"].parent))
        for name, path in models.items():
            text = text.replace("{" + name + "}", str(path))
        return text

    assert_refused_in_one_line(*run(capsys, *[filled(a) for a in argv]), filled(words))
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.npz").exists()


def test_the_cell_ids_hash_the_model_and_its_statistics_not_their_paths(models, tmp_path):
    import shutil

    from tubedagger.host.experiment import HostRunSpec, plan

    def ids(model, vecnormalize=None):
        spec = HostRunSpec(env_id=TOY_ID, expert=f"sb3:{model}", algorithms=("bc",), seeds=(0,),
                           vecnormalize=None if vecnormalize is None else str(vecnormalize))
        return [cell.cell_id for cell in plan(spec)]

    model = tmp_path / "model.zip"
    shutil.copy(models["ppo"], model)
    before = ids(model)
    assert ids(shutil.copy(model, tmp_path / "moved.zip")) == before  # the same bytes elsewhere: the same cell
    shutil.copy(models["ppo_vn"], model)  # the model changed under the same path: a new cell
    changed = ids(model)
    assert changed != before
    stats = tmp_path / "vn.pkl"
    shutil.copy(models["vn"], stats)
    with_stats = ids(model, stats)
    assert with_stats != changed
    shutil.copy(models["vn3"], stats)  # other statistics under the same path: a new cell
    assert ids(model, stats) != with_stats
    plain = HostRunSpec(env_id=TOY_ID, expert="tubedagger.host.toy:point_mass_expert", algorithms=("bc",))
    from tubedagger.host.experiment import expert_identity

    assert expert_identity(plain) == plain.expert  # a module:callable is its name: earlier ids stay as they were
