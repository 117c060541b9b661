"""Tube queries on hand-worked values, jit/vmap, horizon rules, volumes, validation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.tube import (
    Tube,
    ball_tube,
    contains,
    log_volume,
    ratio,
    slice_index,
    validate_tube,
    volume,
)


def rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def ellipse_metric(semi_axes, angle=0.0):
    """Symmetric metric of an ellipse with these semi-axes, rotated by `angle` (radius 1)."""
    r = rotation(angle)
    return (r @ np.diag(1.0 / np.asarray(semi_axes)) @ r.T).astype(np.float32)


def single(center, metric, radius=1.0, horizon_rule="hold"):
    return Tube(t=jnp.zeros(1), center=jnp.asarray([center], jnp.float32), metric=jnp.asarray([metric]),
                radius=jnp.asarray([radius], jnp.float32), horizon_rule=horizon_rule)


def moving_tube(horizon_rule="hold"):
    """Three 2-D slices: balls of radius 1, 2, 3 centred at (0, 0), (1, 0), (2, 0)."""
    t = 0.1 * np.arange(3)
    center = np.stack([np.arange(3.0), np.zeros(3)], axis=1)
    return ball_tube(t, center, np.array([1.0, 2.0, 3.0]), horizon_rule=horizon_rule)


def test_ball_ratio_and_contains():
    tube = ball_tube([0.0], [[1.0, 1.0]], 2.0)
    assert tube.horizon == 1 and tube.dim == 2
    assert float(ratio(tube, 0, jnp.array([1.0, 1.0]))) == 0.0
    assert float(ratio(tube, 0, jnp.array([3.0, 1.0]))) == pytest.approx(1.0)
    assert float(ratio(tube, 0, jnp.array([1.0, -2.0]))) == pytest.approx(1.5)
    assert bool(contains(tube, 0, jnp.array([3.0, 1.0])))  # the boundary is inside
    assert not bool(contains(tube, 0, jnp.array([3.01, 1.0])))


def test_axis_aligned_ellipse_ratio():
    tube = single([0.0, 0.0], ellipse_metric([2.0, 1.0]))
    for x, expected in [([2.0, 0.0], 1.0), ([0.0, 1.0], 1.0), ([1.0, 0.5], math.sqrt(0.5)), ([0.0, 2.0], 2.0)]:
        assert float(ratio(tube, 0, jnp.array(x))) == pytest.approx(expected, rel=1e-6)


def test_rotated_ellipse_ratio():
    # Long semi-axis 2 along (1, 1), short semi-axis 1 along (-1, 1); radius 2 doubles both.
    tube = single([1.0, -1.0], ellipse_metric([2.0, 1.0], math.pi / 4), radius=2.0)
    diagonal, anti = np.array([1.0, 1.0]) / math.sqrt(2), np.array([-1.0, 1.0]) / math.sqrt(2)
    center = np.array([1.0, -1.0])
    for x, expected in [(center + 4 * diagonal, 1.0), (center + 2 * anti, 1.0), (center + 2 * diagonal, 0.5),
                        (center + 2 * diagonal + anti, math.sqrt(0.5))]:
        assert float(ratio(tube, 0, jnp.asarray(x, jnp.float32))) == pytest.approx(expected, rel=1e-6)


def test_jit_and_vmap_over_steps_and_states():
    tube = moving_tube()
    steps = jnp.array([0, 1, 2, 2])
    xs = jnp.array([[0.5, 0.0], [1.0, 2.0], [5.0, 0.0], [2.0, -1.5]])
    expected = np.array([0.5, 1.0, 1.0, 0.5])
    batched = jax.jit(jax.vmap(ratio, in_axes=(None, 0, 0)))(tube, steps, xs)
    np.testing.assert_allclose(batched, expected, rtol=1e-6)
    # One state against every step, and every state at one step.
    per_step = jax.vmap(ratio, in_axes=(None, 0, None))(tube, jnp.arange(3), xs[1])
    np.testing.assert_allclose(per_step, [math.sqrt(5), 1.0, math.sqrt(5) / 3], rtol=1e-6)
    per_state = jax.vmap(contains, in_axes=(None, None, 0))(tube, 2, xs)
    assert per_state.tolist() == [True, True, True, True]
    assert jax.jit(contains)(tube, 0, xs[1]).dtype == jnp.bool_


def test_tube_is_a_pytree_with_a_static_rule():
    tube = moving_tube("outside")
    assert len(jax.tree_util.tree_leaves(tube)) == 4
    moved = jax.jit(lambda tb: tb.replace(center=tb.center + 1.0))(tube)
    assert moved.horizon_rule == "outside"
    np.testing.assert_allclose(moved.center, tube.center + 1.0)


def test_slice_index_clamps_and_follows_the_horizon_rule():
    hold, outside = moving_tube("hold"), moving_tube("outside")
    assert [int(slice_index(hold, s)) for s in (-5, -1, 0, 2, 3, 100)] == [0, 0, 0, 2, 2, 2]
    assert [int(slice_index(outside, s)) for s in (-5, 0, 2, 3, 100)] == [0, 0, 2, 3, 3]
    assert slice_index(hold, 7).dtype == jnp.int32
    assert int(jax.jit(slice_index)(outside, jnp.int32(9))) == 3


def test_steps_past_the_horizon():
    hold, outside = moving_tube("hold"), moving_tube("outside")
    x = jnp.array([2.0, 0.0])  # the centre of the last slice
    steps = jnp.array([-1, 0, 2, 3, 50])
    np.testing.assert_allclose(jax.vmap(ratio, in_axes=(None, 0, None))(hold, steps, x), [2.0, 2.0, 0.0, 0.0, 0.0])
    past = jax.jit(jax.vmap(ratio, in_axes=(None, 0, None)))(outside, steps, x)
    np.testing.assert_allclose(past[:3], [2.0, 2.0, 0.0])
    assert np.all(np.isposinf(past[3:]))
    assert not bool(contains(outside, 3, x)) and bool(contains(hold, 3, x))


def test_ball_volumes_match_the_formula():
    r = np.array([0.5, 1.0, 2.0])
    disc = ball_tube(np.arange(3.0), np.zeros((3, 2)), r)
    np.testing.assert_allclose(volume(disc), math.pi * r**2, rtol=1e-5)
    sphere = ball_tube(np.arange(3.0), np.ones((3, 3)), r)
    np.testing.assert_allclose(volume(sphere), 4.0 / 3.0 * math.pi * r**3, rtol=1e-5)
    np.testing.assert_allclose(log_volume(sphere), np.log(4.0 / 3.0 * math.pi * r**3), rtol=1e-5)


def test_ellipse_volume_and_high_dimensional_log_volume():
    ellipse = single([0.0, 0.0], ellipse_metric([2.0, 0.5], 0.3), radius=3.0)
    assert float(volume(ellipse)[0]) == pytest.approx(math.pi * 2.0 * 0.5 * 9.0, rel=1e-5)
    # n = 244, radius 0.1: the volume underflows float32, its log does not.
    big = ball_tube([0.0], np.zeros((1, 244)), 0.1)
    expected = 122 * math.log(math.pi) - math.lgamma(123) + 244 * math.log(0.1)
    assert float(log_volume(big)[0]) == pytest.approx(expected, rel=1e-5)


def test_validate_accepts_good_tubes():
    # Returns None on a good tube and raises on a bad one (the cases below).
    assert validate_tube(moving_tube()) is None
    assert validate_tube(single([0.0, 0.0], ellipse_metric([3.0, 0.01], 1.0))) is None


def replace_index(array, index, value):
    array = np.array(array)
    array[index] = value
    return jnp.asarray(array)


@pytest.mark.parametrize("field, index, value, message", [
    ("center", (1, 0), np.nan, r"tube\.center\[1, 0\] = nan; all values must be finite"),
    ("t", (2,), np.inf, r"tube\.t\[2\] = inf"),
    ("metric", (0, 1, 1), np.nan, r"tube\.metric\[0, 1, 1\] = nan"),
    ("radius", (2,), 0.0, r"tube\.radius\[2\] = 0\.0; radii must be > 0"),
    ("radius", (1,), -1.5, r"tube\.radius\[1\] = -1\.5; radii must be > 0"),
])
def test_validate_rejects_bad_values(field, index, value, message):
    tube = moving_tube()
    bad = tube.replace(**{field: replace_index(getattr(tube, field), index, value)})
    with pytest.raises(ValueError, match=message):
        validate_tube(bad)


def test_validate_rejects_non_positive_definite_metrics():
    tube = moving_tube()
    indefinite = tube.replace(metric=replace_index(tube.metric, 1, np.diag([1.0, -1.0])))
    with pytest.raises(ValueError, match=r"tube\.metric\[1\] is not positive definite: eigenvalues in \[-1, 1\]"):
        validate_tube(indefinite)
    singular = tube.replace(metric=replace_index(tube.metric, 2, np.diag([1.0, 0.0])))
    with pytest.raises(ValueError, match=r"tube\.metric\[2\] is not positive definite"):
        validate_tube(singular)
    # Tiny but positive: condition number 1e8 is above the default 1/rtol.
    with pytest.raises(ValueError, match=r"exceed 1e-06 \* the largest"):
        validate_tube(tube.replace(metric=replace_index(tube.metric, 0, np.diag([1.0, 1e-8]))))
    skew = tube.replace(metric=replace_index(tube.metric, 0, [[1.0, 0.5], [-0.5, 1.0]]))
    with pytest.raises(ValueError, match=r"tube\.metric\[0\] is not symmetric"):
        validate_tube(skew)


def test_validate_rejects_bad_shapes_and_rules():
    tube = moving_tube()
    with pytest.raises(ValueError, match=r"tube\.metric has shape \(3, 2, 3\); expected \(3, 2, 2\)"):
        validate_tube(tube.replace(metric=jnp.zeros((3, 2, 3))))
    with pytest.raises(ValueError, match=r"tube\.t has shape \(2,\); expected \(3,\)"):
        validate_tube(tube.replace(t=jnp.zeros(2)))
    with pytest.raises(ValueError, match=r"tube\.radius has shape \(3, 1\)"):
        validate_tube(tube.replace(radius=jnp.ones((3, 1))))
    with pytest.raises(ValueError, match=r"tube\.center has shape \(3,\); expected \(T, n\)"):
        validate_tube(tube.replace(center=jnp.zeros(3)))
    with pytest.raises(ValueError, match=r"tube\.horizon_rule = 'wrap'; allowed: 'hold', 'outside'"):
        validate_tube(tube.replace(horizon_rule="wrap"))
    with pytest.raises(ValueError, match=r"tube\.radius has dtype int32"):
        validate_tube(tube.replace(radius=jnp.ones(3, jnp.int32)))
