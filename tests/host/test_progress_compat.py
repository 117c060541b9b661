"""A progress file written before a field of the carry existed still loads: the field takes its default."""

import numpy as np

from tubedagger.host.progress_file import from_bytes, to_bytes


def test_a_carry_saved_without_demo_seconds_loads_with_zero_seconds():
    old = {"demo_calls": np.int32(30), "buffer": {"obs": np.ones((2, 3), np.float32)}}
    template = {"demo_calls": np.int32(0), "demo_seconds": np.float64(0.0),
                "buffer": {"obs": np.zeros((2, 3), np.float32)}}
    loaded = from_bytes(template, to_bytes(old), defaults={"demo_seconds": np.float64(0.0)})
    assert int(loaded["demo_calls"]) == 30 and float(loaded["demo_seconds"]) == 0.0
    np.testing.assert_array_equal(loaded["buffer"]["obs"], np.ones((2, 3)))
    new = dict(template, demo_seconds=np.float64(12.5))
    assert float(from_bytes(template, to_bytes(new))["demo_seconds"]) == 12.5
