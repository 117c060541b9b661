"""An aligner defined in a test file is one class plus its registration: the tube gate compares the slice it
chooses, and sweep files name it (canonical, part of the cell identity), as ARCHITECTURE's "where to add" says."""

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.experiments import SweepConfig, plan
from tubedagger.loop import LoopParams, RunParams, get_algorithm
from tubedagger.loop.gates import LoopSpec
from tubedagger.loop.step import episode_start, gated_step
from tubedagger.tube import ball_tube
from tubedagger.tube.align import ALIGNERS, NoAlignState
from tubedagger.tube.tube import slice_index


@dataclasses.dataclass(frozen=True, kw_only=True)
class LagAligner:
    """Compare the state at step t with slice t - lag (a novice known to run `lag` steps behind)."""

    name: ClassVar[str] = "lag"
    lag: int = 1

    def init(self) -> NoAlignState:
        return NoAlignState()

    def align(self, tube, state, step, x):
        return self.current(tube, state, step), state

    def current(self, tube, state, step):
        return slice_index(tube, jnp.maximum(jnp.asarray(step, jnp.int32) - self.lag, 0))


@pytest.fixture
def lag_aligner(monkeypatch):
    monkeypatch.setitem(ALIGNERS, LagAligner.name, LagAligner)


def test_the_tube_gate_compares_the_slice_a_new_aligner_chooses(lag_aligner):
    # Slice s is centred at s along the first axis: a state at 3 is inside slice 3 only.
    centers = np.stack([np.arange(10.0), np.zeros(10)], axis=1)
    tube = ball_tube(jnp.arange(10.0), centers, 0.5)
    gate = get_algorithm("tube").make_gate({"aligner": {"name": "lag", "lag": 2}}, tube=tube)
    assert gate.aligner == LagAligner(lag=2)
    spec = LoopSpec(obs_size=2, action_size=1)
    params = RunParams(gate=gate.params(), loop=LoopParams()).as_arrays()
    episode = episode_start(gate)
    obs = jnp.array([3.0, 0.0])
    episode, decision, _, _ = gated_step(gate, params, None, episode, spec=spec, obs=obs, proposed=jnp.zeros(1),
                                         members=jnp.zeros((1, 1)), expert_action=jnp.zeros(1), t=jnp.int32(5),
                                         iteration=jnp.int32(0), key=jax.random.PRNGKey(0),
                                         unit_noise=jnp.zeros(1))
    assert int(gate.compared_slice(episode.gate, jnp.int32(5))) == 3
    assert float(decision.score) == pytest.approx(0.0, abs=1e-6)  # at slice 3's centre: no doubt at all
    step_gate = get_algorithm("tube").make_gate({}, tube=tube)
    _, plain, _, _ = gated_step(step_gate, params, None, episode_start(step_gate), spec=spec, obs=obs,
                                proposed=jnp.zeros(1), members=jnp.zeros((1, 1)), expert_action=jnp.zeros(1),
                                t=jnp.int32(5), iteration=jnp.int32(0), key=jax.random.PRNGKey(0),
                                unit_noise=jnp.zeros(1))
    assert float(plain.score) == pytest.approx(4.0)  # slice 5 is 2 away, radius 0.5


def test_a_sweep_file_names_a_new_aligner_canonically(lag_aligner):
    base = dict(name="lag", env="nav2d", seeds=(0,), algorithms=("tube",))
    lagged = SweepConfig(**base, options={"tube": {"aligner": "lag"}})
    assert lagged.options["tube"]["aligner"] == {"name": "lag", "lag": 1}
    explicit = SweepConfig(**base, options={"tube": {"aligner": {"name": "lag", "lag": 1}}})
    assert [c.cell_id for c in plan(lagged, "h")] == [c.cell_id for c in plan(explicit, "h")]
    assert [c.cell_id for c in plan(lagged, "h")] != [c.cell_id for c in plan(SweepConfig(**base), "h")]
    with pytest.raises(ValueError, match="aligner 'lag' has no parameter 'w'; allowed: lag"):
        SweepConfig(**base, options={"tube": {"aligner": {"name": "lag", "w": 3}}})
