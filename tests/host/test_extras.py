"""The host driver's extras are pinned, in the test extra, and installed within the stack's pins."""

import tomllib
from importlib.metadata import version
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_gym_and_minari_extras_are_pinned_and_part_of_test():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    assert extras["gym"] == ["gymnasium[mujoco]==1.3.0"]
    assert "minari==0.5.4" in extras["minari"]
    assert {"gymnasium[mujoco]==1.3.0", "minari==0.5.4"} <= set(extras["test"])
    assert "h5py==3.16.0" in extras["minari"] and "h5py==3.16.0" in extras["test"]  # Minari's hdf5 storage
    assert 'pip install -e ".[gym]"' in (ROOT / "docs" / "gymnasium.md").read_text()


def test_installed_versions_keep_the_pins():
    pins = dict(d.split("==") for d in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"])
    for name in ("jax", "jaxlib", "mujoco", "numpy"):
        assert version(name) == pins[name], name
    assert version("gymnasium") == "1.3.0"


def test_the_sb3_extra_pins_torch_to_its_cpu_build_and_is_part_of_test():
    """Plain `torch` would resolve to the newest release, a multi-GB CUDA build: the pin keeps 2.13.0, whose CPU
    build our machines hold (pyproject's comment)."""
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert extras["sb3"] == ["stable-baselines3==2.9.2", "torch==2.13.0"]
    assert set(extras["sb3"]) <= set(extras["test"])
    assert version("stable-baselines3") == "2.9.2" and version("torch").startswith("2.13.0")
    assert 'pip install -e ".[sb3]"' in (ROOT / "docs" / "experts.md").read_text()
