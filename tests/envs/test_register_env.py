"""A user's env, end to end: one `register_env` call, then the registry, an expert, a tube and a sweep use it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from tubedagger.envs import make_env, register_env, registered_names
from tubedagger.envs import registry


class Cart1D(Env):
    """A cart on a line pushed towards 0: x = (position, velocity), action (1,) a force in [-1, 1]."""

    def __init__(self, dt: float = 0.1):
        self._dt = dt

    observation_size = property(lambda self: 2)
    action_size = property(lambda self: 1)
    backend = property(lambda self: "cart1d")
    dt = property(lambda self: self._dt)

    def reset(self, rng: jax.Array) -> State:
        return self.reset_to(self.nominal_state() + jax.random.uniform(rng, (2,), minval=-0.1, maxval=0.1))

    def step(self, state: State, action: jax.Array) -> State:
        x, v = state.pipeline_state
        v = v + self._dt * (jnp.clip(action[0], -1.0, 1.0) - 0.2 * v)
        x = x + self._dt * v
        new = jnp.stack([x, v])
        return state.replace(pipeline_state=new, obs=new, reward=-(x ** 2), done=(jnp.abs(x) > 5.0).astype(jnp.float32))

    # the env protocol (tubedagger.envs.protocol)
    def state_sizes(self):
        return 1, 1

    def physical_parts(self, pipeline_state):
        return pipeline_state[:1], pipeline_state[1:]

    def nominal_state(self):
        return jnp.array([1.0, 0.0], jnp.float32)

    def reset_to(self, x, key=None):
        x = jnp.asarray(x, jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=x, obs=x, reward=zero, done=zero, metrics={}, info={})

    def success(self, state):
        return jnp.zeros_like(state.done)


class NoState(Cart1D):
    """An env without the protocol (no physical state): registering it is refused."""

    state_sizes = None


@pytest.fixture
def cart1d():
    """Registers Cart1D as "cart1d" for one test and removes it afterwards (the registry is per process)."""
    spec = register_env("cart1d", Cart1D, solved_reward=-5.0, episode_length=40)
    yield spec
    registry.ENV_SPECS.pop("cart1d", None)


def test_register_env_derives_the_facts_and_the_registry_builds_and_names_it(cart1d):
    assert (cart1d.obs_size, cart1d.action_size, cart1d.state_size, cart1d.dt) == (2, 1, 2, pytest.approx(0.1))
    assert cart1d.env_class == f"{__name__}:Cart1D" and cart1d.solved_source == "user" and cart1d.backends == ()
    env = make_env("cart1d")
    assert env.episode_length == 40 and isinstance(env.unwrapped, Cart1D)
    assert registry.env_name_of(env) == "cart1d" and registry.env_name_of(make_env("nav2d")) == "nav2d"
    assert "cart1d" in registered_names() and "cart1d" not in registry.ENV_NAMES  # ENV_NAMES: the built-in ones
    with pytest.raises(ValueError, match="cart1d has its own dynamics; backend must be None or 'cart1d'"):
        make_env("cart1d", backend="generalized")
    with pytest.raises(ValueError, match="unknown backend 'warp' for ant; allowed: generalized, positional"):
        registry.env_spec("ant").backend("warp")
    from tubedagger.experts.presets import preset_for

    preset = preset_for("cart1d", num_timesteps=400_000)  # no preset of its own: the generic one at its length
    assert (preset.episode_length, preset.num_timesteps) == (40, 400_000) and "generic" in preset.source


def test_an_env_registered_with_published_ppo_hyperparameters_trains_with_them(cart1d):
    from tubedagger.experts.presets import preset_for

    spec = register_env("cart1d_ppo", Cart1D, solved_reward=-5.0, episode_length=40,
                        ppo_preset={"num_timesteps": 500_000, "unroll_length": 7, "episode_length": 40, "source": "mine"})
    try:
        preset = preset_for("cart1d_ppo", num_envs=16)
        assert (preset.num_timesteps, preset.unroll_length, preset.num_envs, preset.source) == (500_000, 7, 16, "mine")
        assert spec.ppo_preset["unroll_length"] == 7 and "generic" in preset_for("cart1d").source
        register_env("cart1d_ppo", Cart1D, solved_reward=-5.0, episode_length=40, replace=True,
                     ppo_preset={"unrolls": 7})
        with pytest.raises(ValueError, match="env 'cart1d_ppo': its ppo_preset has no PPOPreset field 'unrolls'"):
            preset_for("cart1d_ppo")
        with pytest.raises(ValueError, match="ppo_preset 7; allowed: a dict of PPOPreset fields"):
            register_env("cart1d_ppo", Cart1D, solved_reward=-5.0, episode_length=40, replace=True, ppo_preset=7)
    finally:
        registry.ENV_SPECS.pop("cart1d_ppo", None)


@pytest.mark.parametrize("name, kwargs, message", [
    ("ant", {}, "env name 'ant' is taken \\(built in\\); allowed: a new name$"),
    ("cart1d", {}, "env name 'cart1d' is taken \\(registered\\); allowed: a new name, or replace=True"),
    ("2cart", {}, "env name '2cart'; allowed: a Python identifier"),
    ("other", {"solved_reward": float("nan")}, "solved_reward nan; allowed: a finite number"),
    ("other", {"episode_length": 0}, "episode_length 0; allowed: an integer >= 1"),
    ("other", {"solved_source": "mine"}, "solved_source 'mine'; allowed: paper, .*user"),
])
def test_bad_registrations_name_the_value(cart1d, name, kwargs, message):
    with pytest.raises(ValueError, match=message):
        register_env(name, Cart1D, **{"solved_reward": 0.0, "episode_length": 10, **kwargs})
    assert "other" not in registry.ENV_SPECS


def test_an_env_without_a_physical_state_is_refused():
    with pytest.raises(ValueError, match="env 'nostate': NoState has no physical state.*state_sizes"):
        register_env("nostate", NoState, solved_reward=0.0, episode_length=10)
    assert "nostate" not in registry.ENV_SPECS


def cart_picture():
    """Cart1D's picture: the line from above, with a cliff left of -5 as its named unsafe set."""
    from tubedagger.envs.picture import EnvPicture

    return EnvPicture(obs_names=("x", "v"), background=lambda ax: ax.axvline(0.0, color="green"),
                      unsafe_sets={"cliff": lambda: [[-10.0, -5.0]]})


def test_an_env_with_its_own_picture_is_drawn_through_one_hook(tmp_path, capsys):
    """The picture is one field of the registration: the tube's top-down figure and `--unsafe NAME` take it."""
    from tubedagger.cli import main
    from tubedagger.experiments.tube_figures import write_figures
    from tubedagger.tube import ball_tube
    from tubedagger.tube.io import load_tube, save_tube

    register_env("cart1d_pic", Cart1D, solved_reward=-5.0, episode_length=40, picture="test_register_env:cart_picture")
    try:
        centers = np.stack([np.linspace(1.0, 0.0, 5), np.zeros(5)], axis=1)
        path = save_tube(ball_tube(np.arange(5.0), centers, 0.2), tmp_path / "cart.npz", {"env": "cart1d_pic"})
        tube, meta = load_tube(path)
        written = write_figures(tube, path, meta)
        assert sorted(p.name for p in written) == ["cart-3d.png", "cart-cart1d_pic.png", "cart-volume.png"]
        assert main(["tube", "check", str(path), "--unsafe", "cliff"]) == 0  # the tube stays right of the cliff
        assert main(["tube", "check", str(path), "--unsafe", "walls"]) == 2
        assert "unsafe set 'walls'; allowed: cliff" in capsys.readouterr().err
    finally:
        registry.ENV_SPECS.pop("cart1d_pic", None)


def test_an_entry_point_registers_envs_on_the_first_unknown_name(monkeypatch):
    class Point:
        name, value = "cart", "somepackage.envs:register"

        def load(self):
            return lambda: register_env("cart1d_plugin", Cart1D, solved_reward=0.0, episode_length=10)

    monkeypatch.setattr("importlib.metadata.entry_points", lambda group: [Point()] if group == "tubedagger.envs" else [])
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.delitem(registry.ENV_SPECS, "cart1d_plugin", raising=False)
    try:
        assert registry.env_spec("cart1d_plugin").obs_size == 2
    finally:
        registry.ENV_SPECS.pop("cart1d_plugin", None)


def saved_random_expert(env: str, obs_size: int, action_size: int, folder):
    """The checkpoint folder of an untrained expert of `env` (random weights; tests/envs/test_playground.py too)."""
    from brax.training.acme import running_statistics, specs

    from tubedagger.experts import Expert, NetworkConfig, save_expert

    network = NetworkConfig(obs_size=obs_size, action_size=action_size, policy_hidden_layer_sizes=(8,))
    normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    expert = Expert(network=network, normalizer=normalizer,
                    policy_params=network.make_networks().policy_network.init(jax.random.PRNGKey(0)),
                    metadata={"env": env, "obs_size": obs_size, "action_size": action_size, "backend": None})
    return save_expert(expert, folder)


def test_a_sweep_runs_on_a_registered_env_with_a_checkpointed_expert(cart1d, tmp_path, capsys):
    from tubedagger.cli import envs
    from tubedagger.experiments import SweepConfig, TubeSettings, load_results, run_sweep
    from tubedagger.experts import expert_env, load_expert

    path = saved_random_expert("cart1d", 2, 1, tmp_path / "expert")
    assert isinstance(expert_env(load_expert(path)).unwrapped, Cart1D)  # the checkpoint's env, rebuilt by name

    config = SweepConfig(name="cart", env="cart1d", expert=str(path), seeds=(0,), algorithms=("tube", "dagger"),
                         thresholds={"tube": ((0.5, 0.8),)}, tube=TubeSettings(bound="order", batch_size=64),
                         tube_variants=("state",),
                         loop={"iterations": 2, "eval_episodes": 2, "train_steps": 20, "expert_episodes": 1})
    run_sweep(config, tmp_path / "run")
    rows = load_results(tmp_path / "run")
    assert set(rows["algorithm"]) == {"tube", "dagger"} and set(rows["env"]) == {"cart1d"}
    assert np.isfinite(rows["eval/reward"]).all() and (rows["run/expert_queries"] > 0).all()
    from tubedagger.tube import load_tube

    tube, metadata = load_tube(next((tmp_path / "run" / "tubes").glob("state*.npz")))
    assert tube.dim == 2 and metadata["env"] == "cart1d"  # over the cart's (x, v)

    envs()
    listing = capsys.readouterr().out
    assert "cart1d" in listing and "user" in listing
