"""A policy expert's identity decides whether a stored tube of it is reused: the same identity and source reuse
it, a changed one is refused naming what differs (the cells stored with the old tube stay as they were), and
a new run folder builds the new policy's tube."""

import textwrap

import pytest

from tubedagger.experiments.config import SweepConfig, TubeSettings
from tubedagger.experiments.sweep import run_sweep
from tubedagger.tube import load_tube

LOOP = {"iterations": 1, "eval_episodes": 1, "train_steps": 10, "expert_episodes": 1, "episode_length": 30}
POLICY = """
import jax.numpy as jnp
from tubedagger.experts import PolicyExpert

def act(obs, key):
    return jnp.clip(0.8 * (jnp.array([-4.0, 0.0]) - obs[:2]) - 1.2 * obs[2:4], -1.0, 1.0)

EXPERT = PolicyExpert(act=act, env_name="nav2d", obs_size=4, action_size=2, identity="{identity}")
"""


def _write(folder, identity):
    (folder / "my_policy_q.py").write_text(textwrap.dedent(POLICY.format(identity=identity)))


def test_a_changed_identity_is_refused_and_a_new_run_builds_its_tube(tmp_path, monkeypatch):
    import sys

    monkeypatch.syspath_prepend(str(tmp_path))
    _write(tmp_path, "to-goal v1")
    config = SweepConfig(name="pd", env="nav2d", expert="my_policy_q:EXPERT", seeds=(0,), algorithms=("tube",),
                         loop=LOOP, tube=TubeSettings(batch_size=64))
    run_sweep(config, tmp_path / "run")
    first = load_tube(tmp_path / "run" / "tubes" / "obs.npz")[1]["expert_hash"]
    run_sweep(config, tmp_path / "run")  # the same identity and source: the stored tube is reused
    assert load_tube(tmp_path / "run" / "tubes" / "obs.npz")[1]["expert_hash"] == first

    _write(tmp_path, "to-goal v2")  # the user says the policy changed
    sys.modules.pop("my_policy_q", None)
    with pytest.raises(Exception, match="expert"):
        run_sweep(config, tmp_path / "run")
    assert load_tube(tmp_path / "run" / "tubes" / "obs.npz")[1]["expert_hash"] == first  # nothing overwritten
    run_sweep(config, tmp_path / "new")
    assert load_tube(tmp_path / "new" / "tubes" / "obs.npz")[1]["expert_hash"] != first
