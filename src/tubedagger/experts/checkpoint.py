"""Expert checkpoints: a directory that alone rebuilds a deterministic policy.

Layout of a checkpoint directory:

  expert.json       format tag, network config, metadata (env, backend, sizes,
                    eval reward, seed, training time, package versions)
  params.msgpack    flax msgpack of {"normalizer": {mean, std},
                    "policy": policy MLP params}

msgpack holds arrays only (no code), so a checkpoint is safe to load from
anywhere; only the policy half of PPO's parameters is kept (the value
network is not needed to act and is 60x larger). Writing goes through a
temporary directory renamed into place, so an interrupted save leaves no
half-written checkpoint and an existing one is only replaced on request.

The paper's experts were published as `brax.io.model` pickles of
(normalizer_state, policy_params, value_params); `import_brax_pickle` reads
them (pickles can run code: load trusted files only).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

import tubedagger
from tubedagger.envs.state import observation_size
from tubedagger.envs.rollout import Policy
from tubedagger.io_utils import PACKAGE_VERSION_KEY, atomic_directory, check_file_header, check_output, file_header

FORMAT = "tubedagger-expert"
FORMAT_VERSION = 1
CONFIG_FILE = "expert.json"
PARAMS_FILE = "params.msgpack"


DISTRIBUTIONS = ("tanh_normal", "normal", "clipped_normal")
"""Action distributions a checkpoint may name: Brax PPO's two, and "clipped_normal", the interactive loop's
novice (`loop.novice.novice_expert`): the network of "tanh_normal" (2 outputs per action, loc and scale), with
mode clip(loc, -1, 1) instead of tanh(loc), because the loop executes the novice's clipped mean."""


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, or does not fit the env it is used with."""


def _json_safe(value):
    """`value` with every non-finite float replaced by None (JSON has no NaN: json.dumps would write invalid JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


@dataclasses.dataclass(frozen=True, kw_only=True)
class NetworkConfig:
    """What rebuilds Brax's PPO policy network."""

    obs_size: int
    action_size: int
    policy_hidden_layer_sizes: tuple[int, ...] = (32, 32, 32, 32)
    normalize_observations: bool = True
    activation: str = "swish"
    """Name of a `jax.nn` activation (Brax's default is swish)."""
    distribution: str = "tanh_normal"
    """Brax action distribution; its mode is tanh(mean), inside [-1, 1]."""

    def __post_init__(self):
        for name in ("obs_size", "action_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise CheckpointError(f"network {name} = {value!r}; allowed: an integer >= 1")
        sizes = self.policy_hidden_layer_sizes
        if not isinstance(sizes, (tuple, list)) or not all(
                isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in sizes):
            raise CheckpointError(f"network policy_hidden_layer_sizes = {sizes!r}; allowed: a list of integers >= 1")
        if not isinstance(self.normalize_observations, bool):
            raise CheckpointError(f"network normalize_observations = {self.normalize_observations!r}; "
                                  "allowed: true or false")
        if not isinstance(self.activation, str) or not callable(getattr(jax.nn, self.activation, None)):
            raise CheckpointError(f"network activation = {self.activation!r}; allowed: a jax.nn activation "
                                  "(swish, relu, tanh, ...)")
        if self.distribution not in DISTRIBUTIONS:
            raise CheckpointError(f"network distribution = {self.distribution!r}; allowed: "
                                  f"{', '.join(DISTRIBUTIONS)}")

    def make_networks(self):
        """The Brax `PPONetworks` (value net at its default size, unused)."""
        from brax.training import types
        from brax.training.acme import running_statistics
        from brax.training.agents.ppo import networks as ppo_networks

        activation = getattr(jax.nn, self.activation, None)
        if activation is None:
            raise CheckpointError(f"unknown activation {self.activation!r} in checkpoint")
        preprocess = running_statistics.normalize if self.normalize_observations else types.identity_observation_preprocessor
        return ppo_networks.make_ppo_networks(
            self.obs_size,
            self.action_size,
            preprocess_observations_fn=preprocess,
            policy_hidden_layer_sizes=tuple(self.policy_hidden_layer_sizes),
            activation=activation,
            # clipped_normal shares tanh_normal's network; only the map from its outputs to an action differs.
            distribution_type="tanh_normal" if self.distribution == "clipped_normal" else self.distribution,
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Expert:
    """A loaded expert: network config, parameters and metadata."""

    network: NetworkConfig
    normalizer: Any
    """brax RunningStatisticsState (mean, std: (obs_size,))."""
    policy_params: Any
    """flax params of the policy MLP."""
    metadata: dict

    @property
    def obs_size(self) -> int:
        return self.network.obs_size

    @property
    def action_size(self) -> int:
        return self.network.action_size

    @property
    def env_name(self) -> str | None:
        return self.metadata.get("env")

    def policy(self, deterministic: bool = True) -> Policy:
        """A jittable policy `(obs (obs_size,), key) -> action (action_size,)`."""
        from brax.training.agents.ppo import networks as ppo_networks

        if self.network.distribution == "clipped_normal":
            return self._clipped_policy(deterministic)
        make = ppo_networks.make_inference_fn(self.network.make_networks())
        inference = make((self.normalizer, self.policy_params), deterministic=deterministic)
        return lambda obs, key: inference(obs, key)[0]

    def _clipped_policy(self, deterministic: bool) -> Policy:
        """clip(loc, -1, 1), or clip(loc + scale z, -1, 1) with scale = softplus(.) + 0.001 as Brax's tanh_normal."""
        network = self.network.make_networks().policy_network
        size = self.action_size

        def policy(obs, key):
            out = network.apply(self.normalizer, self.policy_params, obs)
            loc = out[..., :size]
            if not deterministic:
                scale = jax.nn.softplus(out[..., size:]) + 0.001
                loc = loc + scale * jax.random.normal(key, loc.shape)
            return jnp.clip(loc, -1.0, 1.0)

        return policy

    def check_env(self, env) -> None:
        """Raise CheckpointError unless the env's obs/action sizes match this expert's."""
        env_obs, env_act = observation_size(env), int(env.action_size)
        if (env_obs, env_act) != (self.obs_size, self.action_size):
            raise CheckpointError(
                f"expert for {self.env_name!r} has obs_size {self.obs_size} and action_size {self.action_size}, "
                f"but the env has obs_size {env_obs} and action_size {env_act}; allowed: an expert trained on "
                "this env"
            )


def _normalizer_dict(normalizer) -> dict:
    # Acting needs only mean and std; the running count is a Brax UInt64 struct.
    return {k: np.asarray(getattr(normalizer, k), dtype=np.float32) for k in ("mean", "std")}


def _template(network: NetworkConfig):
    from brax.training.acme import specs
    from brax.training.acme import running_statistics

    normalizer = running_statistics.init_state(specs.Array((network.obs_size,), jnp.dtype("float32")))
    # Shapes only (the restored bytes replace every leaf): an eager init runs each layer's ops one by one,
    # ~2 s of a warm sweep's start.
    policy = jax.eval_shape(network.make_networks().policy_network.init, jax.random.PRNGKey(0))
    return normalizer, policy


def save_expert(expert: Expert, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write `expert` as a checkpoint directory at `path` (atomically; its parent folder must exist).

    Non-finite numbers in the metadata (an evaluation that went NaN) are
    written as null: expert.json stays valid JSON.
    """
    path = Path(path)
    check_output(path, kind="folder", overwrite=overwrite, what="checkpoint folder")
    config = {
        **file_header(FORMAT, FORMAT_VERSION),
        "network": dataclasses.asdict(expert.network),
        "metadata": _json_safe(expert.metadata),
    }
    try:
        text = json.dumps(config, indent=2, sort_keys=True, allow_nan=False) + "\n"
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"cannot write {path / CONFIG_FILE}: metadata is not JSON ({e})") from None
    payload = {"normalizer": _normalizer_dict(expert.normalizer), "policy": jax.device_get(expert.policy_params)}
    with atomic_directory(path, overwrite=overwrite, parents=False) as tmp:
        (tmp / PARAMS_FILE).write_bytes(serialization.to_bytes(payload))
        (tmp / CONFIG_FILE).write_text(text)
    return path


def _read_config(path: Path) -> dict:
    config_path = path / CONFIG_FILE
    if not config_path.is_file():
        raise CheckpointError(f"{path} is not an expert checkpoint: {CONFIG_FILE} is missing")
    try:
        config = json.loads(config_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"corrupt checkpoint {config_path}: {e}") from None
    check_file_header(config, where=config_path, format_name=FORMAT, versions=(FORMAT_VERSION,), error=CheckpointError)
    if not isinstance(config.get("network"), dict):
        raise CheckpointError(f"corrupt checkpoint {config_path}: 'network' is {config.get('network')!r}, "
                              "not a table of network settings")
    if not isinstance(config.get("metadata"), dict):
        raise CheckpointError(f"corrupt checkpoint {config_path}: 'metadata' is {config.get('metadata')!r}, "
                              "not a table")
    return config


def _network_from(config: dict, config_path: Path) -> tuple[NetworkConfig, tuple]:
    """The NetworkConfig of expert.json; every problem is a CheckpointError naming expert.json."""
    fields = dict(config["network"])
    try:
        if isinstance(fields.get("policy_hidden_layer_sizes"), list):
            fields["policy_hidden_layer_sizes"] = tuple(fields["policy_hidden_layer_sizes"])
        network = NetworkConfig(**fields)
        template = _template(network)
    except CheckpointError as e:
        raise CheckpointError(f"corrupt checkpoint {config_path}: {e}") from None
    except Exception as e:  # unknown or missing fields (TypeError), what Brax refuses to build
        raise CheckpointError(f"corrupt network config in {config_path}: {type(e).__name__}: {e}") from None
    return network, template


def load_expert(path: str | Path, *, env=None, env_name: str | None = None) -> Expert:
    """Load an expert from a checkpoint directory or a legacy Brax pickle.

    Args:
      path: a directory written by `save_expert` / `tubedagger train-expert`,
        or a `brax.io.model` pickle file (then `env_name` is required).
      env: if given, the expert's obs/action sizes are checked against it.
      env_name: the env a pickle was trained on (a directory knows its own);
        for a directory it must match the recorded env.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no expert checkpoint at {path}")
    if path.is_file():
        if env_name is None:
            raise CheckpointError(f"{path} is a file (a Brax pickle?); pass env_name / --env to import it")
        expert = import_brax_pickle(path, env_name)
    else:
        config = _read_config(path)
        network, (normalizer, policy) = _network_from(config, path / CONFIG_FILE)
        params_path = path / PARAMS_FILE
        if not params_path.is_file():
            raise CheckpointError(f"corrupt checkpoint {path}: {PARAMS_FILE} is missing")
        target = {"normalizer": _normalizer_dict(normalizer), "policy": policy}
        try:
            restored = serialization.from_bytes(target, params_path.read_bytes())
            _check_shapes(target, restored, params_path, path / CONFIG_FILE)
        except CheckpointError:
            raise
        except Exception as e:  # msgpack raises several unrelated types on bad bytes
            raise CheckpointError(f"corrupt checkpoint {params_path}: {type(e).__name__}: {e}") from None
        bad = [jax.tree_util.keystr(where) for where, leaf in jax.tree_util.tree_leaves_with_path(restored)
               if not np.all(np.isfinite(np.asarray(leaf)))]
        if bad:
            raise CheckpointError(f"corrupt checkpoint {params_path}: NaN or inf in {', '.join(bad[:3])}"
                                  f"{' and more' if len(bad) > 3 else ''}; a policy needs finite parameters")
        normalizer = normalizer.replace(**{k: jnp.asarray(v) for k, v in restored["normalizer"].items()})
        expert = Expert(network=network, normalizer=normalizer, policy_params=restored["policy"], metadata=config["metadata"])
        if env_name is not None and expert.env_name not in (None, env_name):
            raise CheckpointError(f"expert at {path} was trained on {expert.env_name!r}, not {env_name!r}")
    if env is not None:
        expert.check_env(env)
    return expert


def _check_shapes(target, restored, where, config_path) -> None:
    want = jax.tree_util.tree_map(np.shape, target)
    got = jax.tree_util.tree_map(np.shape, restored)
    if want != got:
        raise CheckpointError(f"{where} and {config_path} disagree: parameter shapes {got} do not match the "
                              f"network config {want} (one of the two files is from another checkpoint)")


def import_brax_pickle(path: str | Path, env_name: str) -> Expert:
    """Read a `brax.io.model.save_params` pickle of PPO params (trusted files only!).

    Sizes and widths are read off the arrays; `env_name` goes into metadata.
    """
    from brax.io import model

    from tubedagger.envs.registry import env_spec

    spec = env_spec(env_name)
    if not Path(path).is_file():
        raise CheckpointError(f"no pickle file at {path}")
    warnings.warn(
        f"loading pickle {path}: pickles can execute code, load them from trusted files only",
        stacklevel=2,
    )
    try:
        params = model.load_params(str(path))
        normalizer, policy = params[0], params[1]
        layers = policy["params"]
        names = sorted(layers, key=lambda n: int(n.split("_")[-1]))
        widths = tuple(int(layers[n]["bias"].shape[0]) for n in names)
        obs_size = int(np.shape(normalizer.mean)[0])
    except Exception as e:
        raise CheckpointError(f"{path} is not a Brax PPO params pickle: {type(e).__name__}: {e}") from None
    if widths[-1] % 2:
        raise CheckpointError(f"{path}: the policy's last layer has {widths[-1]} outputs; a Brax PPO policy has "
                              "2 per action (mean and scale)")
    action_size = widths[-1] // 2
    if (obs_size, action_size) != (spec.obs_size, spec.action_size):
        raise CheckpointError(f"{path} has obs/action sizes ({obs_size}, {action_size}) but --env {env_name} has "
                              f"({spec.obs_size}, {spec.action_size}); is it an expert for another env?")
    network = NetworkConfig(obs_size=obs_size, action_size=action_size, policy_hidden_layer_sizes=widths[:-1])
    metadata = {
        "env": env_name,
        "backend": "generalized",
        "obs_size": network.obs_size,
        "action_size": network.action_size,
        "source": f"imported from brax pickle {Path(path).name}",
        PACKAGE_VERSION_KEY: tubedagger.__version__,
    }
    return Expert(network=network, normalizer=normalizer, policy_params=policy, metadata=metadata)
