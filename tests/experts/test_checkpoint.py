"""Checkpoint round trip, legacy pickle import, and every bad-input path."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.experts import CheckpointError, Expert, NetworkConfig, import_brax_pickle, load_expert, save_expert
from tubedagger.io_utils import atomic_directory


def random_expert(obs_size=4, action_size=2, seed=0, env="nav2d") -> Expert:
    """An untrained expert with random weights and a non-trivial normalizer."""
    from brax.training.acme import specs
    from brax.training.acme import running_statistics

    network = NetworkConfig(obs_size=obs_size, action_size=action_size, policy_hidden_layer_sizes=(8, 8))
    normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    normalizer = normalizer.replace(mean=jnp.arange(obs_size, dtype=jnp.float32), std=jnp.full(obs_size, 2.0))
    params = network.make_networks().policy_network.init(jax.random.PRNGKey(seed))
    meta = {"env": env, "obs_size": obs_size, "action_size": action_size}
    return Expert(network=network, normalizer=normalizer, policy_params=params, metadata=meta)


def actions(expert, obs):
    policy = expert.policy()
    return jax.vmap(lambda o: policy(o, jax.random.PRNGKey(0)))(obs)


def test_round_trip_gives_the_same_policy(tmp_path):
    expert = random_expert()
    path = save_expert(expert, tmp_path / "ckpt")
    loaded = load_expert(path)
    obs = jax.random.normal(jax.random.PRNGKey(1), (16, 4))
    np.testing.assert_allclose(actions(loaded, obs), actions(expert, obs), atol=1e-6)
    assert loaded.metadata == expert.metadata and loaded.network == expert.network
    a = actions(loaded, obs)
    assert np.all(np.abs(a) <= 1.0) and a.shape == (16, 2)
    # The policy is jittable with the one call shape (obs, key) -> action.
    assert jax.jit(loaded.policy())(obs[0], jax.random.PRNGKey(0)).shape == (2,)


def test_existing_directory_is_refused_and_kept(tmp_path):
    path = save_expert(random_expert(seed=0), tmp_path / "ckpt")
    before = (path / "params.msgpack").read_bytes()
    with pytest.raises(FileExistsError, match="--overwrite"):
        save_expert(random_expert(seed=1), path)
    assert (path / "params.msgpack").read_bytes() == before
    save_expert(random_expert(seed=1), path, overwrite=True)
    assert (path / "params.msgpack").read_bytes() != before


def test_interrupted_write_leaves_nothing(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(tmp_path / "ckpt") as tmp:
            (tmp / "params.msgpack").write_bytes(b"half")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_missing_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="no expert checkpoint"):
        load_expert(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="expert.json is missing"):
        load_expert(tmp_path / "empty")


@pytest.mark.parametrize("damage", ["truncate_params", "garbage_params", "garbage_config", "delete_params", "version"])
def test_corrupt_checkpoint_is_a_clear_error_and_nothing_changes(tmp_path, damage):
    path = save_expert(random_expert(), tmp_path / "ckpt")
    params, config = path / "params.msgpack", path / "expert.json"
    if damage == "truncate_params":
        params.write_bytes(params.read_bytes()[:100])
    elif damage == "garbage_params":
        params.write_bytes(b"\x00\x01 not msgpack")
    elif damage == "garbage_config":
        config.write_text("{not json")
    elif damage == "delete_params":
        params.unlink()
    else:
        config.write_text(json.dumps({**json.loads(config.read_text()), "format_version": 99}))
    files = {p.name: p.read_bytes() for p in path.iterdir()}
    with pytest.raises(CheckpointError, match="corrupt|format_version"):
        load_expert(path)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == files


def test_shape_mismatch_with_config_is_corrupt(tmp_path):
    path = save_expert(random_expert(obs_size=4), tmp_path / "ckpt")
    config = json.loads((path / "expert.json").read_text())
    config["network"]["obs_size"] = 5
    (path / "expert.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match="do not match the network config"):
        load_expert(path)


def test_size_mismatch_with_env_names_both(tmp_path, pendulum):
    path = save_expert(random_expert(obs_size=4, action_size=2), tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match=r"obs_size 4 and action_size 2, but the env has obs_size 4 and "
                                              r"action_size 1"):
        load_expert(path, env=pendulum)


def test_env_name_mismatch(tmp_path):
    path = save_expert(random_expert(env="nav2d"), tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match="trained on 'nav2d', not 'inverted_pendulum'"):
        load_expert(path, env_name="inverted_pendulum")


def test_legacy_brax_pickle_import(tmp_path):
    from brax.io import model

    expert = random_expert(obs_size=4, action_size=1, env="inverted_pendulum")
    value_params = {"params": {"hidden_0": {"kernel": np.zeros((4, 3)), "bias": np.zeros(3)}}}
    pickle_path = tmp_path / "ip.ckpt"
    model.save_params(str(pickle_path), (expert.normalizer, expert.policy_params, value_params))
    with pytest.warns(UserWarning, match="trusted files only"):
        imported = import_brax_pickle(pickle_path, "inverted_pendulum")
    assert imported.network.policy_hidden_layer_sizes == (8, 8) and imported.action_size == 1
    obs = jax.random.normal(jax.random.PRNGKey(2), (8, 4))
    np.testing.assert_allclose(actions(imported, obs), actions(expert, obs), atol=1e-6)
    with pytest.warns(UserWarning):
        assert load_expert(pickle_path, env_name="inverted_pendulum").obs_size == 4
    with pytest.raises(CheckpointError, match="pass env_name"):
        load_expert(pickle_path)
    (tmp_path / "bad.ckpt").write_bytes(b"not a pickle")
    with pytest.warns(UserWarning), pytest.raises(CheckpointError, match="not a Brax PPO params pickle"):
        import_brax_pickle(tmp_path / "bad.ckpt", "inverted_pendulum")
    with pytest.raises(ValueError, match="unknown environment"):
        import_brax_pickle(pickle_path, "pendulumm")


@pytest.mark.parametrize("edit, match", [
    (lambda c: c["network"].update(obs_size="four"), "obs_size = 'four'"),
    (lambda c: c["network"].update(obs_size=-4), "obs_size = -4"),
    (lambda c: c["network"].update(action_size=2.0), "action_size = 2.0"),
    (lambda c: c["network"].update(activation="sigmoidd"), "activation = 'sigmoidd'"),
    (lambda c: c["network"].update(distribution="beta"), "distribution = 'beta'"),
    (lambda c: c["network"].update(policy_hidden_layer_sizes=[8, 0]), r"policy_hidden_layer_sizes = \(8, 0\)"),
    (lambda c: c["network"].update(wings=2), "unexpected keyword argument 'wings'"),
    (lambda c: c["network"].pop("obs_size"), "obs_size"),
    (lambda c: c.update(network=[1, 2]), "'network' is \\[1, 2\\]"),
    (lambda c: c.update(metadata="nav2d"), "'metadata' is 'nav2d'"),
])
def test_a_bad_expert_json_blames_expert_json(tmp_path, edit, match):
    path = save_expert(random_expert(), tmp_path / "ckpt")
    config = json.loads((path / "expert.json").read_text())
    edit(config)
    (path / "expert.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match=match) as info:
        load_expert(path)
    message = str(info.value)
    assert "expert.json" in message and "params.msgpack" not in message, message


def test_non_finite_metadata_is_written_as_valid_json(tmp_path):
    expert = random_expert()
    expert.metadata["eval_reward"] = {"mean": float("nan"), "std": float("inf"), "episodes": 16}
    path = save_expert(expert, tmp_path / "ckpt")
    text = (path / "expert.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text)["metadata"]["eval_reward"] == {"mean": None, "std": None, "episodes": 16}
    assert load_expert(path).metadata["eval_reward"]["mean"] is None


def test_save_refuses_a_missing_parent_and_a_file(tmp_path):
    from tubedagger.io_utils import MissingParentError

    with pytest.raises(MissingParentError, match="does not exist"):
        save_expert(random_expert(), tmp_path / "typo" / "ckpt")
    (tmp_path / "file").write_text("mine")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        save_expert(random_expert(), tmp_path / "file", overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"] and (tmp_path / "file").read_text() == "mine"


def test_a_pickle_for_another_env_is_refused_with_both_sizes(tmp_path):
    from brax.io import model

    expert = random_expert(obs_size=4, action_size=1, env="inverted_pendulum")
    pickle_path = tmp_path / "ip.ckpt"
    model.save_params(str(pickle_path), (expert.normalizer, expert.policy_params, {}))
    with pytest.warns(UserWarning), pytest.raises(CheckpointError, match=r"\(4, 1\) but --env nav2d has \(4, 2\)"):
        import_brax_pickle(pickle_path, "nav2d")
    with pytest.raises(CheckpointError, match="no pickle file"):
        import_brax_pickle(tmp_path / "missing.ckpt", "nav2d")
