"""Tube files: round trip, overwrite policy, and every bad-file path."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.tube import Tube, TubeFileError, ball_tube, load_tube, memory_bytes, save_tube

META = {"env": "nav2d", "seed": 3, "alpha": 0.05, "tags": ["a", "b"]}


def sample_tube(horizon_rule="hold", scale=1.0):
    rng = np.random.default_rng(0)
    root = rng.normal(size=(4, 3, 3))
    metric = root @ np.swapaxes(root, 1, 2) + 3 * np.eye(3)  # symmetric positive definite
    return Tube(t=jnp.arange(4, dtype=jnp.float32) * 0.05, center=jnp.asarray(rng.normal(size=(4, 3)), jnp.float32),
                metric=jnp.asarray(metric, jnp.float32), radius=jnp.asarray(scale * (1.0 + np.arange(4)), jnp.float32),
                horizon_rule=horizon_rule)


def write_npz(path, **arrays):
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)
    return path


def tube_arrays(tube, **format_keys):
    header = {"format": "tubedagger-tube", "format_version": 1, "horizon_rule": "hold", **format_keys}
    arrays = {name: np.asarray(getattr(tube, name)) for name in ("t", "center", "metric", "radius")}
    return {**arrays, "metadata_json": np.array(json.dumps(header))}


def test_round_trip(tmp_path):
    tube = sample_tube("outside")
    path = save_tube(tube, tmp_path / "tube.npz", META)
    loaded, metadata = load_tube(path, expect_env="nav2d", expect_dim=3)
    for name in ("t", "center", "metric", "radius"):
        got = getattr(loaded, name)
        assert got.dtype == jnp.float32
        np.testing.assert_array_equal(got, getattr(tube, name))
    assert loaded.horizon_rule == "outside"
    assert metadata == META


def test_file_is_plain_npz_without_pickle(tmp_path):
    path = save_tube(sample_tube(), tmp_path / "tube", META)  # no suffix: none is appended
    assert path.name == "tube" and sorted(p.name for p in tmp_path.iterdir()) == ["tube"]
    with np.load(path, allow_pickle=False) as npz:
        assert sorted(npz.files) == ["center", "metadata_json", "metric", "radius", "t"]
        header = json.loads(str(npz["metadata_json"]))
    assert header["format"] == "tubedagger-tube" and header["format_version"] == 2 and header["env"] == "nav2d"


def test_existing_file_is_refused_and_kept(tmp_path):
    path = save_tube(sample_tube(scale=1.0), tmp_path / "tube.npz", META)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite"):
        save_tube(sample_tube(scale=2.0), path, META)
    assert path.read_bytes() == before
    save_tube(sample_tube(scale=2.0), path, META, overwrite=True)
    loaded, _ = load_tube(path)
    np.testing.assert_allclose(loaded.radius, 2.0 * (1.0 + np.arange(4)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tube.npz"]  # no temporary left behind


def test_save_rejects_bad_tubes_and_metadata(tmp_path):
    tube = sample_tube()
    with pytest.raises(ValueError, match=r"radius\[0\]"):
        save_tube(tube.replace(radius=-tube.radius), tmp_path / "a.npz", META)
    with pytest.raises(ValueError, match="reserved"):
        save_tube(tube, tmp_path / "b.npz", {"format": "mine"})
    with pytest.raises(ValueError, match="JSON"):
        save_tube(tube, tmp_path / "c.npz", {"env": object()})
    assert list(tmp_path.iterdir()) == []


def test_missing_file(tmp_path):
    with pytest.raises(TubeFileError, match="no tube file at"):
        load_tube(tmp_path / "nothing.npz")


@pytest.mark.parametrize("content", [b"", b"not a zip file at all", b"PK\x03\x04garbage"])
def test_garbage_file(tmp_path, content):
    path = tmp_path / "tube.npz"
    path.write_bytes(content)
    with pytest.raises(TubeFileError, match="cannot read"):
        load_tube(path)


def test_truncated_file(tmp_path):
    path = save_tube(sample_tube(), tmp_path / "tube.npz", META)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(TubeFileError):
        load_tube(path)


def test_single_npy_is_not_a_tube(tmp_path):
    path = tmp_path / "tube.npz"
    with open(path, "wb") as handle:
        np.save(handle, np.zeros(3))
    with pytest.raises(TubeFileError, match="single .npy"):
        load_tube(path)


def test_pickled_object_arrays_are_rejected(tmp_path):
    arrays = tube_arrays(sample_tube())
    arrays["center"] = np.array([{"evil": 1}, None], dtype=object)
    path = write_npz(tmp_path / "tube.npz", **arrays)
    with pytest.raises(TubeFileError, match="cannot read") as error:
        load_tube(path)
    assert isinstance(error.value, ValueError)
    arrays = tube_arrays(sample_tube())
    arrays["metadata_json"] = np.array({"format": "tubedagger-tube"}, dtype=object)
    with pytest.raises(TubeFileError, match="cannot read"):
        load_tube(write_npz(tmp_path / "meta.npz", **arrays))


def test_wrong_format_and_version(tmp_path):
    tube = sample_tube()
    with pytest.raises(TubeFileError, match="has format 'other'; expected 'tubedagger-tube'"):
        load_tube(write_npz(tmp_path / "a.npz", **tube_arrays(tube, format="other")))
    with pytest.raises(TubeFileError, match="format_version 3; this version reads 1, 2"):
        load_tube(write_npz(tmp_path / "b.npz", **tube_arrays(tube, format_version=3)))
    arrays = tube_arrays(tube)
    del arrays["metadata_json"]
    with pytest.raises(TubeFileError, match="no metadata_json"):
        load_tube(write_npz(tmp_path / "c.npz", **arrays))
    arrays = tube_arrays(tube)
    arrays["metadata_json"] = np.array("{not json")
    with pytest.raises(TubeFileError, match="not valid JSON"):
        load_tube(write_npz(tmp_path / "d.npz", **arrays))


def test_missing_arrays_and_wrong_dtypes(tmp_path):
    arrays = tube_arrays(sample_tube())
    del arrays["metric"], arrays["radius"]
    with pytest.raises(TubeFileError, match=r"lacks the arrays \['metric', 'radius'\]"):
        load_tube(write_npz(tmp_path / "a.npz", **arrays))
    arrays = tube_arrays(sample_tube())
    arrays["radius"] = np.array(["1", "2", "3", "4"])
    with pytest.raises(TubeFileError, match="array 'radius' has dtype <U1"):
        load_tube(write_npz(tmp_path / "b.npz", **arrays))


def test_invalid_tube_in_file(tmp_path):
    arrays = tube_arrays(sample_tube())
    arrays["radius"] = np.array([1.0, 0.0, 1.0, 1.0], np.float32)
    with pytest.raises(TubeFileError, match=r"invalid tube: tube\.radius\[1\] = 0\.0"):
        load_tube(write_npz(tmp_path / "a.npz", **arrays))
    arrays = tube_arrays(sample_tube(), horizon_rule="wrap")
    with pytest.raises(TubeFileError, match="horizon_rule = 'wrap'"):
        load_tube(write_npz(tmp_path / "b.npz", **arrays))


def test_wrong_env_and_dim(tmp_path):
    path = save_tube(sample_tube(), tmp_path / "tube.npz", META)
    with pytest.raises(TubeFileError, match="tube for env 'nav2d', expected 'humanoid'"):
        load_tube(path, expect_env="humanoid")
    with pytest.raises(TubeFileError, match="state dim 3, expected 4"):
        load_tube(path, expect_dim=4)
    no_env = save_tube(ball_tube([0.0], [[0.0, 0.0]], 1.0), tmp_path / "no_env.npz", {})
    with pytest.raises(TubeFileError, match="tube for env None, expected 'nav2d'"):
        load_tube(no_env, expect_env="nav2d")


def test_memory_bytes():
    assert memory_bytes(1, 1) == 16
    assert memory_bytes(1000, 244) == 1000 * (244 * 244 + 244 + 2) * 4 == 239_128_000
    assert memory_bytes(4, 3) == sample_tube().t.nbytes + sum(
        getattr(sample_tube(), name).nbytes for name in ("center", "metric", "radius"))
    with pytest.raises(ValueError, match="must be >= 1"):
        memory_bytes(0, 3)


def test_extras_round_trip_and_bad_extras(tmp_path):
    from tubedagger.tube import load_tube_extras

    tube = ball_tube(np.arange(3.0), np.zeros((3, 2)), 0.5)
    path = save_tube(tube, tmp_path / "x.npz", {"env": "nav2d"}, extras={"farthest": np.ones((3, 2))})
    extras = load_tube_extras(path)
    assert list(extras) == ["farthest"] and extras["farthest"].shape == (3, 2)
    assert "extra_farthest" not in load_tube(path)[1]
    with pytest.raises(ValueError, match="leading axis"):
        save_tube(tube, tmp_path / "y.npz", {}, extras={"farthest": np.ones((4, 2))})
    assert not (tmp_path / "y.npz").exists()


def test_format_1_tubes_from_compute_tube_read_as_per_step_sphere(tmp_path):
    """Every format-1 tube that compute_tube wrote sampled the sphere and bounded each step alone."""
    tube = sample_tube()
    computed = write_npz(tmp_path / "old.npz", **tube_arrays(tube, bound="order", gamma=0.2, samples=512))
    _, metadata = load_tube(computed)
    assert (metadata["statement"], metadata["initial_set"], metadata["legacy_format"]) == ("per-step", "sphere", 1)
    # A format-1 file that no GoTube run wrote gets no statement: nothing is guessed.
    _, metadata = load_tube(write_npz(tmp_path / "hand.npz", **tube_arrays(tube, env="nav2d")))
    assert "statement" not in metadata and "initial_set" not in metadata


def test_format_2_keeps_the_statement_it_was_given(tmp_path):
    path = save_tube(sample_tube(), tmp_path / "new.npz", {"statement": "joint", "initial_set": "reset", "bound": "order"})
    _, metadata = load_tube(path)
    assert (metadata["statement"], metadata["initial_set"]) == ("joint", "reset") and "legacy_format" not in metadata
