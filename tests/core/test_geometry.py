"""SE(2) poses: composition, inverse, apply, angle wrapping (swarm/geometry.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core.geometry import IDENTITY, Pose2D, relative_bearing, wrap_angle

pytestmark = pytest.mark.unit

coord = st.floats(-100.0, 100.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)
points = st.tuples(coord, coord)


def assert_pose_close(a: Pose2D, b: Pose2D, tol: float = 1e-9) -> None:
    assert abs(a.x - b.x) < tol and abs(a.y - b.y) < tol, (a, b)
    assert abs(wrap_angle(a.theta - b.theta)) < tol, (a, b)


@hsettings(deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_is_congruent_and_in_range(a):
    w = wrap_angle(a)
    assert -math.pi <= w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_angle_known_values():
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(math.pi) == -math.pi  # half-open: +pi maps to -pi
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_angle(2 * math.pi + 0.25) == pytest.approx(0.25)


def test_wrap_angle_half_open_just_below_minus_pi():
    a = math.nextafter(-math.pi, -math.inf)
    assert -math.pi <= wrap_angle(a) < math.pi


@hsettings(deadline=None)
@given(poses, poses, poses)
def test_composition_is_associative(a, b, c):
    assert_pose_close((a * b) * c, a * (b * c), 1e-8)


@hsettings(deadline=None)
@given(poses)
def test_inverse_composes_to_identity(p):
    assert_pose_close(p * p.inverse(), IDENTITY)
    assert_pose_close(p.inverse() * p, IDENTITY)


@hsettings(deadline=None)
@given(poses, poses, points)
def test_apply_agrees_with_composition(a, b, q):
    """(a * b).apply(q) == a.apply(b.apply(q)), and apply of the inverse undoes apply."""
    q = np.array(q)
    np.testing.assert_allclose((a * b).apply(q), a.apply(b.apply(q)), atol=1e-8)
    np.testing.assert_allclose(a.inverse().apply(a.apply(q)), q, atol=1e-8)


def test_apply_hand_example_and_shapes():
    p = Pose2D(1.0, 2.0, math.pi / 2)
    np.testing.assert_allclose(p.apply(np.array([1.0, 0.0])), [1.0, 3.0], atol=1e-12)
    pts = np.zeros((4, 5, 2))
    assert p.apply(pts).shape == (4, 5, 2)
    np.testing.assert_allclose(p.apply(pts)[..., 0], 1.0)
    np.testing.assert_allclose(p.apply(pts)[..., 1], 2.0)


def test_composition_hand_example():
    a = Pose2D(1.0, 0.0, math.pi / 2)
    b = Pose2D(2.0, 0.0, math.pi / 2)
    assert_pose_close(a * b, Pose2D(1.0, 2.0, -math.pi))


@hsettings(deadline=None)
@given(poses, points)
@example(Pose2D(0.0, 0.0, 0.0), (1.0, 1.0))
def test_relative_bearing_points_at_the_point(p, q):
    if math.hypot(q[0] - p.x, q[1] - p.y) < 1e-6:
        return
    b = relative_bearing(p, q)
    d = math.hypot(q[0] - p.x, q[1] - p.y)
    seen = p.apply(np.array([d * math.cos(b), d * math.sin(b)]))
    np.testing.assert_allclose(seen, q, atol=1e-8)


def test_list_round_trip():
    p = Pose2D(1.5, -2.0, 0.3)
    assert Pose2D.from_seq(p.to_list()) == p
    assert all(isinstance(v, float) for v in Pose2D.from_seq([1, 2, 3]))
