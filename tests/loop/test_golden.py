"""Golden metrics: fixed seeds on nav2d, every gate, identical to the recorded run.

`golden/nav2d_metrics.npz` holds `<gate>|<metric>` arrays of the run in
`loop_helpers.golden_metrics`. The gates of the paper were recorded before
gates owned their parameters and before the step function was shared, and
have matched since; `python tests/loop/golden/regenerate.py` rewrites the
file from the current code, for a change whose effect on these numbers is
explained in its commit. Integers must match exactly; floats to float32
rounding of one machine to another (rtol 1e-5). Each gate is its own
compiled program (~10 s here). The run resets through
`loop_helpers.SeededReset`, the host driver's reset, so that
`test_drivers_agree` checks the host driver against the same file
(`golden_run`) without compiling the loop again.
"""

from pathlib import Path

import numpy as np
import pytest
from loop_helpers import GOLDEN_SETUPS, golden_metrics, golden_tube

GOLDEN = Path(__file__).parent / "golden" / "nav2d_metrics.npz"


def golden_run(name: str) -> dict:
    """The recorded metrics of golden setup `name` ({metric: array})."""
    with np.load(GOLDEN) as data:
        run = {key.split("|", 1)[1]: data[key] for key in data.files if key.startswith(f"{name}|")}
    assert run, f"no golden metrics for {name}"
    return run


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def short_tube(nav2d, nav2d_expert):
    return golden_tube(nav2d, nav2d_expert)


def test_every_registered_gate_has_a_golden_run(golden):
    from tubedagger.loop import ALGORITHMS

    recorded = {key.split("|", 1)[0] for key in golden}
    covered = {algorithm for algorithm, _ in GOLDEN_SETUPS.values()}
    assert set(ALGORITHMS) - {"ensemble"} <= covered  # `ensemble` is Menda's rule: its own tests; the golden
    assert recorded == set(GOLDEN_SETUPS)              # run's ensemble is the coupled (hysteresis) rule


@pytest.mark.parametrize("name", list(GOLDEN_SETUPS))
def test_metrics_match_the_golden_run(name, nav2d, nav2d_expert, short_tube):
    metrics = golden_metrics(name, nav2d, nav2d_expert, short_tube)
    for key, value in golden_run(name).items():
        got = np.asarray(metrics[key])
        if np.issubdtype(value.dtype, np.floating):
            np.testing.assert_allclose(got, value, rtol=1e-5, atol=1e-5, err_msg=f"{name}: {key}")
        else:
            np.testing.assert_array_equal(got, value, err_msg=f"{name}: {key}")
