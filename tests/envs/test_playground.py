"""MuJoCo Playground's env interface through `envs.playground.PlaygroundEnv`: registry, protocol, a sweep.

The default suite drives the adapter with `Slider`, an MJX env written to Playground's `MjxEnv` interface
(Playground itself is not in the test extra: its `warp-lang` requirement adds ~3 s to every import of MJX).
`-m slow`: a sweep of TubeDAgger and DAgger on that env, and Playground's own CartpoleBalance through the
README's example.
"""

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from flax import struct
from mujoco import mjx

from tubedagger.envs import make_env, register_env, registry
from tubedagger.envs.playground import PlaygroundEnv
from tubedagger.envs.state import nominal_state, physical_state, reset_to

SLIDER = """<mujoco><option timestep="0.05"/><worldbody>
  <body><joint name="x" type="slide" axis="1 0 0" damping="0.5"/><geom type="sphere" size="0.1" mass="1"/></body>
  <body pos="0 1 0"><joint name="spin" type="ball"/><geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.05"/></body>
</worldbody><actuator><motor joint="x" gear="5" ctrllimited="true" ctrlrange="-1 1"/></actuator></mujoco>"""


@struct.dataclass
class PlaygroundState:
    """Playground's `State` layout."""

    data: Any
    obs: Any
    reward: Any
    done: Any
    metrics: dict
    info: dict


class Slider:
    """A slider pushed to x = 0 beside a free-spinning ball joint, with the `MjxEnv` members the adapter reads."""

    dt = 0.05
    action_size = 1

    def __init__(self):
        self.mj_model = mujoco.MjModel.from_xml_string(SLIDER)
        self.mjx_model = mjx.put_model(self.mj_model, impl="jax")

    def reset(self, rng):
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32).at[0].set(jax.random.uniform(rng, (), minval=0.5,
                                                                                          maxval=1.0))
        data = mjx.forward(self.mjx_model, mjx.make_data(self.mj_model, impl="jax").replace(qpos=qpos))
        zero = jnp.zeros((), jnp.float32)
        return PlaygroundState(data, self._get_obs(data, {}), zero, zero, {"reward/x": zero}, {"rng": rng})

    def step(self, state, action):
        data = mjx.step(self.mjx_model, state.data.replace(ctrl=action))
        done = (jnp.abs(data.qpos[0]) > 3.0).astype(jnp.float32)
        metrics = {**state.metrics, "reward/x": -data.qpos[0] ** 2}
        return state.replace(data=data, obs=self._get_obs(data, state.info), reward=1.0 - data.qpos[0] ** 2,
                             done=done, metrics=metrics)

    def _get_obs(self, data, info):
        return jnp.concatenate([data.qpos[:1], data.qvel[:1], data.xpos[1]])


@pytest.fixture
def slider():
    spec = register_env("playground_slider", lambda: PlaygroundEnv(Slider(), registry_name="playground_slider"),
                        solved_reward=10.0, episode_length=30)
    yield spec
    registry.ENV_SPECS.pop("playground_slider", None)


def test_the_adapter_is_a_brax_env_with_mujocos_physical_state(slider):
    assert (slider.obs_size, slider.action_size, slider.state_size, slider.dt) == (5, 1, 1 + 4 + 1 + 3, 0.05)
    assert slider.env_class == "tubedagger.envs.playground:PlaygroundEnv"
    env = make_env("playground_slider")
    assert registry.env_name_of(env) == "playground_slider" and env.episode_length == 30
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    x = physical_state(env, state)
    assert x.shape == (9,) and np.allclose(x, np.concatenate([state.pipeline_state.qpos, state.pipeline_state.qvel]))
    assert np.allclose(nominal_state(env), np.r_[0.0, 1.0, 0.0, 0.0, 0.0, np.zeros(4)])
    stepped = jax.jit(env.step)(state, jnp.ones(1))
    assert stepped.pipeline_state.qvel[0] > 0 and set(stepped.info) >= {"rng", "steps", "truncation"}
    assert float(stepped.reward) == pytest.approx(1.0 - float(stepped.pipeline_state.qpos[0]) ** 2)


def test_reset_to_sets_the_state_runs_kinematics_and_recomputes_the_observation(slider):
    env = make_env("playground_slider")
    target = np.r_[-0.4, 2.0, 0.0, 0.0, 0.0, 0.7, 0.0, 0.0, 0.0].astype(np.float32)  # an unnormalised quaternion
    state = jax.jit(lambda x, k: reset_to(env, x, k))(target, jax.random.PRNGKey(3))
    x = np.asarray(physical_state(env, state))
    assert x[0] == pytest.approx(-0.4) and x[5] == pytest.approx(0.7)
    assert np.allclose(x[1:5], [1.0, 0.0, 0.0, 0.0])  # the ball joint's quaternion scaled to unit length
    assert np.allclose(state.obs, [-0.4, 0.7, -0.4, 0.0, 0.0], atol=1e-6)  # xpos of the slider: kinematics ran


def test_a_vision_env_is_refused():
    class Pixels(Slider):
        def _get_obs(self, data, info):
            return {"pixels/view_0": jnp.zeros((8, 8, 3))}

    with pytest.raises(ValueError, match=r"observes \{'pixels/view_0': \(8, 8, 3\)\}; allowed: envs with one "
                                         "observation vector"):
        PlaygroundEnv(Pixels())


def test_without_playground_the_entry_point_registers_nothing(monkeypatch):
    import sys

    from tubedagger.envs import playground

    monkeypatch.setitem(sys.modules, "mujoco_playground", None)  # `import mujoco_playground` raises ImportError
    before = dict(registry.ENV_SPECS)
    playground.register_known()
    assert registry.ENV_SPECS == before
    with pytest.raises(ImportError, match=r"install it with: pip install 'playground==0.2.0'"):
        playground.playground_factory("CartpoleBalance")


def test_the_package_declares_the_playground_entry_point():
    import tomllib
    from pathlib import Path

    project = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["tubedagger.envs"] == {"playground": "tubedagger.envs.playground:register_known"}
    assert project["optional-dependencies"]["playground"] == ["playground==0.2.0"]


@pytest.mark.slow  # ~280 s on a CPU core: MJX's programs compile slowly inside the loop's
def test_a_sweep_runs_tubedagger_on_a_playground_env(slider, tmp_path):
    from test_register_env import saved_random_expert

    from tubedagger.experiments import SweepConfig, TubeSettings, load_results, run_sweep

    path = saved_random_expert("playground_slider", 5, 1, tmp_path / "expert")
    config = SweepConfig(name="slider", env="playground_slider", expert=str(path), seeds=(0,),
                         algorithms=("tube", "dagger"), thresholds={"tube": ((0.5, 0.8),)},
                         tube=TubeSettings(bound="order", batch_size=64), tube_variants=("state",),
                         loop={"iterations": 2, "eval_episodes": 2, "train_steps": 20, "expert_episodes": 1})
    rows = load_results(run_sweep(config, tmp_path / "run").root)
    assert set(rows["algorithm"]) == {"tube", "dagger"} and set(rows["env"]) == {"playground_slider"}
    assert np.isfinite(rows["eval/reward"]).all() and (rows["run/expert_queries"] > 0).all()
    from tubedagger.tube import load_tube

    tube, metadata = load_tube(next((tmp_path / "run" / "tubes").glob("state*.npz")))
    assert tube.dim == 9 and metadata["env"] == "playground_slider"  # over MuJoCo's (qpos, qvel)


@pytest.mark.slow
def test_cartpole_balance_of_playground_itself(monkeypatch, tmp_path):
    pytest.importorskip("mujoco_playground", reason="MuJoCo Playground is not installed (pip install playground)")
    import re
    import textwrap
    from pathlib import Path

    from mujoco_playground.config import dm_control_suite_params

    from tubedagger.envs.playground import register_playground_env
    from tubedagger.experiments.config import load_sweep_config
    from tubedagger.experts.presets import preset_for

    root = Path(__file__).resolve().parents[2]
    readme = (root / "docs" / "envs.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", readme, flags=re.S) if "register_playground_env(" in b)
    scope = {}
    try:
        exec(compile(textwrap.dedent(block), "docs/envs.md (Playground)", "exec"), scope)  # the README's example as printed
        spec = scope["spec"]
        assert (spec.name, spec.solved_reward, spec.episode_length, spec.obs_size, spec.state_size) == (
            "cartpole_900", 900.0, 1000, 5, 4)
        env = make_env(spec.name)
        state = jax.jit(env.reset)(jax.random.PRNGKey(0))
        again = jax.jit(lambda x, k: reset_to(env, x, k))(physical_state(env, state), jax.random.PRNGKey(1))
        assert np.allclose(again.obs, state.obs, atol=1e-6)  # the same physical state observes the same
        assert float(jax.jit(env.step)(state, jnp.zeros(1)).reward) > 0.9  # upright and centred
        with pytest.raises(ValueError, match="Playground has no env 'Cartpole'; allowed: .*CartpoleBalance"):
            register_playground_env("Cartpole", solved_reward=1.0)
        published, preset = dm_control_suite_params.brax_ppo_config("CartpoleBalance"), preset_for(spec.name)
        assert (preset.num_timesteps, preset.unroll_length, preset.discounting, preset.num_updates_per_batch) == (
            published.num_timesteps, published.unroll_length, published.discounting, published.num_updates_per_batch)
        assert "Playground's published Brax PPO config" in preset.source
        registry.ENV_SPECS.pop("playground_CartpoleBalance", None)
        monkeypatch.setattr(registry, "_plugins_loaded", False)  # the entry point registers it by name
        known = registry.env_spec("playground_CartpoleBalance")
        assert (known.solved_reward, known.solved_source) == (800.0, "provisional")
        config = load_sweep_config(root / "docs" / "playground-cartpole.toml")  # the documented sweep is valid
        assert config.env == "playground_CartpoleBalance" and "tube" in config.algorithms
        _play_draws_a_gif(tmp_path)
    finally:
        registry.ENV_SPECS.pop("cartpole_900", None)
        registry.ENV_SPECS.pop("playground_CartpoleBalance", None)


def _play_draws_a_gif(tmp_path):
    """`tubedagger play` of a (random-weight) expert on the env by name, with a GIF, in a fresh process (MuJoCo
    picks its GL platform on import)."""
    import os
    import subprocess
    import sys

    from test_register_env import saved_random_expert

    path = saved_random_expert("playground_CartpoleBalance", 5, 1, tmp_path / "expert")
    gif = tmp_path / "cartpole.gif"
    done = subprocess.run([sys.executable, "-m", "tubedagger.cli", "play", str(path), "--env",
                           "playground_CartpoleBalance", "--episodes", "1", "--figure", str(gif), "--frames", "4"],
                          capture_output=True, text=True, timeout=600,
                          env={k: v for k, v in os.environ.items() if k != "MUJOCO_GL"})
    if done.returncode == 1 and "could not render offscreen" in done.stderr:
        pytest.skip(f"no offscreen OpenGL on this machine: {done.stderr.strip()}")
    assert done.returncode == 0, done.stderr
    assert "playground_CartpoleBalance: return" in done.stdout
    from PIL import Image

    with Image.open(gif) as image:
        assert image.n_frames == 4 and image.size == (320, 240)


def test_the_analytic_playground_experts_are_policy_experts_of_the_known_envs():
    """`experts.analytic` builds without Playground: the names, sizes and identities the sweep file uses."""
    from tubedagger.envs.playground import KNOWN, PREFIX
    from tubedagger.experts import PolicyExpert
    from tubedagger.experts.analytic import CARTPOLE_BALANCE_PD, POINT_MASS_PD

    for expert, (obs_size, action_size) in ((CARTPOLE_BALANCE_PD, (5, 1)), (POINT_MASS_PD, (4, 2))):
        assert isinstance(expert, PolicyExpert) and expert.env_name[len(PREFIX):] in KNOWN
        action = expert.policy()(jnp.zeros(obs_size), jax.random.PRNGKey(0))
        assert action.shape == (action_size,) and bool(jnp.all(jnp.abs(action) <= 1.0))
    upright_right = jnp.array([0.0, 1.0, 0.1, 0.0, 0.0])  # pole tilted by +0.1 rad: push towards it
    assert float(CARTPOLE_BALANCE_PD.policy()(upright_right, None)[0]) > 0
    assert CARTPOLE_BALANCE_PD.identity != POINT_MASS_PD.identity


@pytest.mark.slow
@pytest.mark.parametrize("name, env", [("CARTPOLE_BALANCE_PD", "playground_CartpoleBalance"),
                                       ("POINT_MASS_PD", "playground_PointMass")])
def test_the_analytic_experts_solve_their_playground_task(name, env):
    pytest.importorskip("mujoco_playground", reason="MuJoCo Playground is not installed (pip install playground)")
    from tubedagger.envs import env_spec
    from tubedagger.envs.playground import register_known
    from tubedagger.experiments.expert_tube import resolve_expert
    from tubedagger.experts import evaluate_expert, expert_env

    register_known()
    expert = resolve_expert(env, f"tubedagger.experts.analytic:{name}").expert
    returns = evaluate_expert(expert, episodes=8, seed=0, env=expert_env(expert))
    assert returns.min() >= env_spec(env).solved_reward, returns  # every episode solves it
