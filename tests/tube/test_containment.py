"""Exact containment and box intersection against hand-worked answers and brute force."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.tube import Tube, ball_tube, boxes_intersect, certify, ellipsoid_contained

I2 = np.eye(2)


def rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def ellipse_metric(semi_axes, angle=0.0):
    """Symmetric metric whose radius-1 ellipse has these semi-axes, rotated by `angle`."""
    r = rotation(angle)
    return r @ np.diag(1.0 / np.asarray(semi_axes)) @ r.T


def brute_force_margin(c1, a1, r1, c2, a2, r2, samples=200_001):
    """1 - max over dense samples of the boundary of E1 (2-D) of ||A2 (x - c2)|| / r2."""
    angle = np.linspace(0.0, 2.0 * np.pi, samples)
    u = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    x = np.asarray(c1) + r1 * np.linalg.solve(a1, u.T).T
    return 1.0 - np.max(np.linalg.norm((x - c2) @ np.asarray(a2).T, axis=1)) / r2


def ball_margin(c1, r1, c2, r2):
    return 1.0 - (np.linalg.norm(np.subtract(c1, c2)) + r1) / r2


@pytest.mark.parametrize("r1, contained", [(1.0, True), (2.0, True), (3.0, False)])
def test_concentric_balls(r1, contained):
    ok, margin = ellipsoid_contained([1.0, 2.0], I2, r1, [1.0, 2.0], I2, 2.0)
    assert ok is contained
    assert margin == pytest.approx(1.0 - r1 / 2.0, abs=1e-12)


@pytest.mark.parametrize("offset, contained", [(0.5, True), (1.0, True), (1.5, False)])
def test_off_centre_ball_inside_touching_crossing(offset, contained):
    c1 = np.array([0.6, 0.8]) * offset  # ||c1 - c2|| = offset
    ok, margin = ellipsoid_contained(c1, I2, 1.0, [0.0, 0.0], I2, 2.0)
    assert ok is contained
    assert margin == pytest.approx(ball_margin(c1, 1.0, [0.0, 0.0], 2.0), abs=1e-12)


def test_balls_in_higher_dimensions():
    rng = np.random.default_rng(1)
    for _ in range(5):
        c1, c2 = rng.normal(size=6), rng.normal(size=6)
        r1, r2 = rng.uniform(0.1, 1.0), rng.uniform(1.0, 4.0)
        _, margin = ellipsoid_contained(c1, np.eye(6), r1, c2, np.eye(6), r2)
        assert margin == pytest.approx(ball_margin(c1, r1, c2, r2), abs=1e-12)


def test_ellipse_inside_a_ball():
    # Semi-axes 1.5 and 0.5 at 30 degrees, centred 0.4 from the centre of a radius-2 ball.
    a1 = ellipse_metric([1.5, 0.5], math.pi / 6)
    c1 = np.array([0.4, 0.0])
    ok, margin = ellipsoid_contained(c1, a1, 1.0, [0.0, 0.0], I2, 2.0)
    assert ok and margin > 0
    assert margin == pytest.approx(brute_force_margin(c1, a1, 1.0, [0.0, 0.0], I2, 2.0), abs=1e-6)


def test_thin_long_ellipse_crossing_a_ball_with_its_centre_inside():
    # Semi-axes 3 and 0.05 centred at the ball centre: the tips stick out of the radius-2 ball.
    a1 = ellipse_metric([3.0, 0.05], 0.7)
    ok, margin = ellipsoid_contained([0.1, -0.1], a1, 1.0, [0.0, 0.0], I2, 2.0)
    assert not ok and margin < -0.4
    assert margin == pytest.approx(brute_force_margin([0.1, -0.1], a1, 1.0, [0.0, 0.0], I2, 2.0), abs=1e-6)


def test_hard_case_offset_orthogonal_to_the_principal_direction():
    # E1: semi-axes 1 (x) and 2 (y), centre shifted along x, so d is orthogonal to the
    # top eigenvector of M^T M (the y axis). On the boundary, |x|^2 = (0.3 + cos)^2 + 4 sin^2
    # peaks at cos = 0.1: 0.16 + 4 * 0.99 = 4.12.
    a1 = np.diag([1.0, 0.5])
    ok, margin = ellipsoid_contained([0.3, 0.0], a1, 1.0, [0.0, 0.0], I2, 3.0)
    assert ok
    assert margin == pytest.approx(1.0 - math.sqrt(4.12) / 3.0, abs=1e-12)
    # Touching exactly: radius sqrt(4.12).
    ok, margin = ellipsoid_contained([0.3, 0.0], a1, 1.0, [0.0, 0.0], I2, math.sqrt(4.12))
    assert ok and abs(margin) < 1e-12
    # Centred: d = 0, the maximum is the longest semi-axis.
    _, margin = ellipsoid_contained([0.0, 0.0], a1, 1.0, [0.0, 0.0], I2, 4.0)
    assert margin == pytest.approx(0.5, abs=1e-12)


def test_near_hard_case():
    # A tiny offset along the principal direction: the secular root sits next to the pole.
    a1 = np.diag([1.0, 0.5])
    for tiny in (1e-3, 1e-8, 1e-14):
        c1 = [0.3, tiny]
        _, margin = ellipsoid_contained(c1, a1, 1.0, [0.0, 0.0], I2, 3.0)
        assert margin == pytest.approx(brute_force_margin(c1, a1, 1.0, [0.0, 0.0], I2, 3.0), abs=1e-6)


def test_rotated_ellipses_against_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(25):
        a1 = ellipse_metric(rng.uniform(0.2, 2.0, size=2), rng.uniform(0, np.pi))
        a2 = ellipse_metric(rng.uniform(1.0, 4.0, size=2), rng.uniform(0, np.pi))
        c1, c2 = rng.normal(size=2), rng.normal(size=2)
        r1, r2 = rng.uniform(0.3, 1.0), rng.uniform(1.0, 2.0)
        ok, margin = ellipsoid_contained(c1, a1, r1, c2, a2, r2)
        expected = brute_force_margin(c1, a1, r1, c2, a2, r2)
        assert margin == pytest.approx(expected, abs=1e-6)
        assert ok is (margin >= -1e-9)


def test_non_symmetric_metrics_describe_the_same_sets():
    # ||Q A (x - c)|| = ||A (x - c)|| for a rotation Q: the answer must not change.
    a1, a2 = ellipse_metric([1.0, 0.3], 0.4), ellipse_metric([2.0, 1.0], 1.1)
    _, reference = ellipsoid_contained([0.2, 0.1], a1, 1.0, [0.0, 0.3], a2, 1.0)
    _, rotated = ellipsoid_contained([0.2, 0.1], rotation(0.9) @ a1, 1.0, [0.0, 0.3], rotation(-2.0) @ a2, 1.0)
    assert rotated == pytest.approx(reference, abs=1e-12)


def test_ellipsoid_contained_rejects_bad_input():
    with pytest.raises(ValueError, match="E1 has dim 2 and E2 dim 3"):
        ellipsoid_contained([0, 0], I2, 1.0, [0, 0, 0], np.eye(3), 1.0)
    with pytest.raises(ValueError, match=r"E2: centre shape \(2,\) and metric shape \(3, 3\)"):
        ellipsoid_contained([0, 0], I2, 1.0, [0, 0], np.eye(3), 1.0)
    with pytest.raises(ValueError, match="radius > 0"):
        ellipsoid_contained([0, 0], I2, -1.0, [0, 0], I2, 1.0)


def test_certify_a_multi_step_tube():
    t = 0.1 * np.arange(4)
    expert = ball_tube(t, np.zeros((4, 2)), 2.0)
    # Steps 0 and 1 inside, step 2 touching, step 3 crossing.
    imitator = ball_tube(t, [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.5, 0.0]], 1.0)
    report = certify(imitator, expert)
    assert report.steps_checked == 4
    assert report.contained.tolist() == [True, True, True, False]
    np.testing.assert_allclose(report.margin, [0.5, 0.25, 0.0, -0.25], atol=1e-7)
    assert report.first_violation == 3 and not report.all_contained
    inside = certify(imitator.replace(center=imitator.center * 0.5), expert)
    assert inside.all_contained and inside.first_violation is None
    with pytest.raises(AttributeError):
        report.all_contained = True  # frozen


def test_certify_ellipse_tube_matches_the_pairwise_check():
    a = jnp.asarray(np.stack([ellipse_metric([1.0, 0.2], 0.3), ellipse_metric([0.5, 1.4], 2.0)]), jnp.float32)
    imitator = Tube(t=jnp.arange(2.0), center=jnp.array([[0.1, 0.0], [0.0, 0.5]]), metric=a, radius=jnp.ones(2))
    expert = ball_tube(np.arange(2.0), np.zeros((2, 2)), 1.5)
    report = certify(imitator, expert)
    for s in range(2):
        ok, margin = ellipsoid_contained(np.asarray(imitator.center[s]), np.asarray(a[s]), 1.0,
                                         np.zeros(2), I2, 1.5)
        assert report.contained[s] == ok and report.margin[s] == pytest.approx(margin, abs=1e-12)
    assert report.first_violation == 1


def test_certify_rejects_mismatched_tubes():
    a, b = ball_tube(np.arange(3.0), np.zeros((3, 2)), 1.0), ball_tube(np.arange(4.0), np.zeros((4, 2)), 1.0)
    with pytest.raises(ValueError, match=r"\(horizon, dim\) = \(3, 2\), expert tube \(4, 2\)"):
        certify(a, b)
    c = ball_tube(np.arange(3.0), np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match=r"\(3, 2\), expert tube \(3, 3\)"):
        certify(a, c)


def unit_disc_tube():
    return ball_tube([0.0], [[0.0, 0.0]], 1.0)


@pytest.mark.parametrize("box, expected", [
    ([1.5, -1.0, 2.0, 1.0], False),  # beside, a gap of 0.5
    ([1.0, -1.0, 2.0, 1.0], True),  # touching at (1, 0)
    ([0.5, -1.0, 2.0, 1.0], True),  # overlapping
    ([-0.2, -0.2, 0.2, 0.2], True),  # the box inside the disc
    ([-3.0, -3.0, 3.0, 3.0], True),  # the disc inside the box
    ([0.75, 0.75, 2.0, 2.0], False),  # corner at distance 1.06
    ([0.7, 0.7, 2.0, 2.0], True),  # corner at distance 0.99
])
def test_ball_and_box(box, expected):
    assert boxes_intersect(unit_disc_tube(), [box]).tolist() == [[expected]]


def test_rotated_ellipse_near_a_box_corner():
    # Semi-axes 2 along (1, -1) and 0.3 along (1, 1): its bounding box reaches |x|, |y| <= 1.43,
    # overlapping the box [1, 2]^2, but the ellipse itself stays far from the corner (1, 1).
    metric = ellipse_metric([2.0, 0.3], -math.pi / 4)
    tube = Tube(t=jnp.zeros(1), center=jnp.zeros((1, 2)), metric=jnp.asarray([metric], jnp.float32), radius=jnp.ones(1))
    q = np.linalg.inv(metric.T @ metric)
    assert np.sqrt(q[0, 0]) > 1.0  # the bounding-box test would say "intersects"
    boxes = [[1.0, 1.0, 2.0, 2.0], [1.0, -2.0, 2.0, -1.0], [-0.1, 0.05, 0.1, 0.25]]
    assert boxes_intersect(tube, boxes).tolist() == [[False, True, True]]


def test_boxes_on_the_first_dims_of_a_coupled_state():
    # 4-D state (x, y, vx, vy) with x and vx correlated: the projection onto (x, y) has
    # half-width sqrt(Q[0, 0]) = 1 along x, while slicing the metric at vx = 0 gives only 0.44.
    q = np.eye(4)
    q[0, 2] = q[2, 0] = 0.9
    w, v = np.linalg.eigh(q)
    metric = v @ np.diag(w**-0.5) @ v.T  # the symmetric A with A^T A = Q^{-1}
    assert 1.0 / np.sqrt((metric.T @ metric)[0, 0]) < 0.45
    tube = Tube(t=jnp.zeros(1), center=jnp.zeros((1, 4)), metric=jnp.asarray([metric], jnp.float32), radius=jnp.ones(1))
    boxes = [[0.95, -0.1, 1.2, 0.1], [1.05, -0.1, 1.2, 0.1]]
    assert boxes_intersect(tube, boxes).tolist() == [[True, False]]


def test_boxes_against_brute_force_over_steps():
    rng = np.random.default_rng(2)
    horizon = 6
    metric = np.stack([ellipse_metric(rng.uniform(0.2, 1.5, 2), rng.uniform(0, np.pi)) for _ in range(horizon)])
    tube = Tube(t=jnp.arange(horizon, dtype=jnp.float32), center=jnp.asarray(rng.normal(size=(horizon, 2)), jnp.float32),
                metric=jnp.asarray(metric, jnp.float32), radius=jnp.asarray(rng.uniform(0.5, 1.5, horizon), jnp.float32))
    lo = rng.uniform(-2.5, 2.0, size=(8, 2))
    boxes = np.concatenate([lo, lo + rng.uniform(0.1, 1.0, size=(8, 2))], axis=1)
    got = boxes_intersect(tube, boxes)
    assert got.shape == (horizon, 8)
    center, a, r = (np.asarray(getattr(tube, n), np.float64) for n in ("center", "metric", "radius"))
    for s in range(horizon):
        for b, box in enumerate(boxes):
            gx, gy = np.meshgrid(np.linspace(box[0], box[2], 300), np.linspace(box[1], box[3], 300))
            points = np.stack([gx.ravel(), gy.ravel()], axis=1)
            best = np.min(np.linalg.norm((points - center[s]) @ a[s].T, axis=1)) / r[s]
            if abs(best - 1.0) > 1e-2:  # the grid cannot decide near-touching cases
                assert got[s, b] == (best <= 1.0), (s, b, best)


def test_boxes_intersect_rejects_bad_boxes():
    tube = unit_disc_tube()
    with pytest.raises(ValueError, match=r"boxes\[1\] = \[0.0, 0.0, -1.0, 1.0\] has lo > hi"):
        boxes_intersect(tube, [[0, 0, 1, 1], [0, 0, -1, 1]])
    with pytest.raises(ValueError, match=r"boxes have shape \(1, 3\); expected \(B, 2k\)"):
        boxes_intersect(tube, [[0, 0, 1]])
    with pytest.raises(ValueError, match=r"1 <= k <= n = 2"):
        boxes_intersect(tube, [[0, 0, 0, 1, 1, 1]])
    assert boxes_intersect(tube, np.zeros((0, 4))).shape == (1, 0)
