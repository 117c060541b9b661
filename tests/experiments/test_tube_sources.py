"""The tube-construction seam: a construction defined in this file runs in a sweep, recorded trajectories
build a sweep's tube, and every source's tube is stored, verified and counted the same way."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.experiments.config import SweepConfig, TubeSettings, sweep_from_dict
from tubedagger.experiments.expert_tube import closed_loop_env, resolve_expert
from tubedagger.experiments.sweep import load_results, plan, run_sweep
from tubedagger.experiments.tube_sources import (SOURCES, BuiltTube, TubeRequest, TubeSource, make_source,
                                                 register_tube_source)
from tubedagger.experiments.tube_store import ensure_tube
from tubedagger.envs.rollout import episode
from tubedagger.tube import ball_tube
from tubedagger.tube.io import TubeFileError, load_tube
from tubedagger.tube.recorded import make_recordings, save_recordings


class BallSource(TubeSource):
    """A toy construction: a ball around the mean of `episodes` expert episodes from the env's resets, radius
    `scale` times the largest distance of a step (no claim, so it calls itself converged only when asked to)."""

    name = "test-ball"

    def __init__(self, *, scale: float = 1.5, episodes: int = 8):
        if scale <= 0:
            raise ValueError(f"scale = {scale!r}; allowed: > 0")
        self.scale, self.episodes = float(scale), int(episodes)

    def record(self, request):
        return {"env": request.env_name, "expert_hash": request.resolved.sha256, "variant": request.space,
                "horizon": request.horizon, "source": self.name, "scale": self.scale, "episodes": self.episodes}

    def build(self, request):
        env, policy = closed_loop_env(request.resolved), request.resolved.expert.policy(deterministic=True)
        keys = jax.random.split(jax.random.PRNGKey(request.seed), self.episodes)
        trajectories = jax.jit(jax.vmap(lambda k: episode(env, policy, k, request.horizon)))(keys)
        obs = np.asarray(trajectories.obs)
        center = obs.mean(axis=0)
        radius = self.scale * np.linalg.norm(obs - center, axis=-1).max(axis=0) + 1e-3
        tube = dataclasses.replace(ball_tube(jnp.arange(request.horizon) * 0.05, center, radius),
                                   coordinates="observation")
        calls = int(np.sum(np.asarray(trajectories.alive) > 0))  # one expert call per live step
        return BuiltTube(tube=tube, metadata={"converged": True, "expert_calls": calls, "statement": "toy ball",
                                              "claim": "none: a test's construction"})

    def identity(self):
        return {"name": self.name, "scale": self.scale, "episodes": self.episodes}


@pytest.fixture
def ball_source():
    register_tube_source(BallSource.name, BallSource)
    yield
    del SOURCES[BallSource.name]


LOOP = {"iterations": 1, "eval_episodes": 1, "train_steps": 10, "expert_episodes": 1, "episode_length": 40}


def test_a_construction_defined_in_a_test_runs_in_a_sweep(tmp_path, ball_source):
    config = SweepConfig(name="ball", env="nav2d", seeds=(0,), algorithms=("tube",), loop=LOOP,
                         tube=TubeSettings(source={"name": "test-ball", "scale": 2.0}))
    rows = load_results(run_sweep(config, tmp_path / "run").root)
    assert len(rows) == 1 and rows.iloc[0]["tube/expert_calls"] == 8 * 40  # the source's own count, recorded
    tube, meta = load_tube(tmp_path / "run" / "tubes" / "obs.npz")
    assert meta["settings"]["source"] == "test-ball" and meta["settings"]["scale"] == 2.0
    assert tube.coordinates == "observation" and tube.horizon == 40
    # The same config resumes with the stored tube; another option is another tube (another cell id).
    run_sweep(config, tmp_path / "run")
    other = dataclasses.replace(config, tube=TubeSettings(source={"name": "test-ball", "scale": 3.0}))
    assert plan(other, "x")[0].cell_id != plan(config, "x")[0].cell_id
    with pytest.raises(ValueError, match="another config"):
        run_sweep(other, tmp_path / "run")
    with pytest.raises(ValueError, match="scale = -1"):
        TubeSettings(source={"name": "test-ball", "scale": -1.0})


def test_naming_the_default_source_changes_no_cell_and_no_config_file():
    plain = SweepConfig(name="a", env="nav2d", algorithms=("tube",))
    named = SweepConfig(name="a", env="nav2d", algorithms=("tube",), tube=TubeSettings(source="gotube"))
    assert named.tube.source is None and named.to_dict() == plain.to_dict()
    assert "source" not in plain.to_dict()["tube"]
    assert [c.cell_id for c in plan(named, "h")] == [c.cell_id for c in plan(plain, "h")]


@pytest.mark.parametrize("source, message", [
    ("nope", "tube.source 'nope' is not a tube source; allowed: gotube, recorded"),
    ({"name": "gotube", "gamma": 0.1}, "'gotube' takes no options"),
    ({"name": "recorded"}, "recordings = None"),
    ({"name": "recorded", "recordings": "missing.npz"}, "recordings missing.npz: no such file"),
    (3, "tube.source = 3; allowed: a source name"),
    ({"name": "no_such_module_x:make"}, "cannot be imported"),
])
def test_a_bad_source_is_refused_when_the_sweep_file_is_read(source, message):
    with pytest.raises(ValueError, match=message):
        sweep_from_dict({"name": "a", "env": "nav2d", "tube": {"source": source}})


def _recordings(tmp_path, *, env_name: str = "nav2d", episodes: int = 40, horizon: int = 30):
    resolved = resolve_expert("nav2d", None)
    env, policy = closed_loop_env(resolved), resolved.expert.policy(deterministic=True)
    keys = jax.random.split(jax.random.PRNGKey(11), episodes)
    trajectories = jax.jit(jax.vmap(lambda k: episode(env, policy, k, horizon)))(keys)
    rec = make_recordings(obs=np.asarray(trajectories.obs), alive=np.asarray(trajectories.alive),
                          actions=np.asarray(trajectories.action), action_low=-np.ones(2), action_high=np.ones(2),
                          metadata={"env": env_name, "dt": 0.05})
    return resolved, save_recordings(rec, tmp_path / f"{env_name}.npz"), int(np.sum(np.asarray(trajectories.alive) > 0))


def test_recorded_trajectories_build_a_sweeps_tube_with_their_calls_counted(tmp_path):
    resolved, path, live_steps = _recordings(tmp_path)
    source = make_source({"name": "recorded", "recordings": str(path), "probe": 4})
    request = TubeRequest(resolved=resolved, space="obs", horizon=30, sigma=0.1)
    tube, info = ensure_tube(tmp_path / "tube.npz", source, request, check_resets=False)
    assert tube.dim == 4 and tube.horizon == 30 and info.scalars["tube/converged"]
    assert info.scalars["tube/expert_calls"] == live_steps  # paid when recorded, counted here
    assert info.scalars["tube/space"] == "obs" and "recorded" in info.scalars["tube/claim"]
    again, _ = ensure_tube(tmp_path / "tube.npz", source, request, check_resets=False)  # verified, reused
    np.testing.assert_array_equal(np.asarray(again.radius), np.asarray(tube.radius))
    # Other options or other recordings are another tube: the stored one is refused, naming the change.
    looser = make_source({"name": "recorded", "recordings": str(path), "probe": 4, "quantile": "max"})
    with pytest.raises(TubeFileError, match="other settings"):
        ensure_tube(tmp_path / "tube.npz", looser, request, check_resets=False)
    # An obs+action tube from the same recordings: the sweep's variant picks the coordinates.
    with_action, _ = ensure_tube(tmp_path / "tube-a.npz", source, dataclasses.replace(request, space="obs+action"),
                                 check_resets=False)
    assert with_action.dim == 6 and with_action.coordinates == "observation+action"


def test_recordings_of_another_env_are_refused(tmp_path):
    resolved, path, _ = _recordings(tmp_path, env_name="inverted_pendulum", episodes=6, horizon=5)
    source = make_source({"name": "recorded", "recordings": str(path), "probe": 2})
    request = TubeRequest(resolved=resolved, space="obs", horizon=5, sigma=0.1)
    with pytest.raises(ValueError, match="records env 'inverted_pendulum', but the sweep runs 'nav2d'"):
        ensure_tube(tmp_path / "tube.npz", source, request, check_resets=False)
    assert not (tmp_path / "tube.npz").exists()
    with pytest.raises(ValueError, match="space is the sweep's tube variant"):
        make_source({"name": "recorded", "recordings": str(path), "space": "state"})
    assert json.loads(json.dumps(source.identity()))["name"] == "recorded"
