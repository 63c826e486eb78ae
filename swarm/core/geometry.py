"""SE(2) poses: composition, inverse, and applying a pose to points.

A `Pose2D(x, y, theta)` is the pose of a child frame in a parent frame: x, y in metres,
theta in radians counter-clockwise. `a * b` composes (b expressed in a's frame), so that
T(A <- C) = T(A <- B) * T(B <- C).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    r = (a + math.pi) % (2.0 * math.pi) - math.pi
    return -math.pi if r >= math.pi else r


class Pose2D(NamedTuple):
    """Pose of a frame in its parent: position [m] and heading [rad]."""

    x: float
    y: float
    theta: float

    def __mul__(self, other: object) -> Pose2D:
        if not isinstance(other, Pose2D):
            return NotImplemented
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap_angle(self.theta + other.theta),
        )

    def inverse(self) -> Pose2D:
        """The pose that undoes this one: `p * p.inverse()` is the identity."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.theta))

    def apply(self, xy: np.ndarray) -> np.ndarray:
        """Points (..., 2) in the child frame -> the same points in the parent frame."""
        pts = np.asarray(xy, dtype=np.float64)
        c, s = math.cos(self.theta), math.sin(self.theta)
        out = np.empty_like(pts)
        out[..., 0] = self.x + c * pts[..., 0] - s * pts[..., 1]
        out[..., 1] = self.y + s * pts[..., 0] + c * pts[..., 1]
        return out

    def to_list(self) -> list[float]:
        """[x, y, theta] as plain floats, for JSON and msgpack."""
        return [float(self.x), float(self.y), float(self.theta)]

    @classmethod
    def from_seq(cls, seq: Iterable[float]) -> Pose2D:
        """The pose of an (x, y, theta) sequence, as `to_list` writes it."""
        x, y, t = seq
        return cls(float(x), float(y), float(t))


IDENTITY = Pose2D(0.0, 0.0, 0.0)


def relative_bearing(pose: Pose2D, point: tuple[float, float]) -> float:
    """Bearing [rad] of a point as seen from a pose's body frame."""
    return wrap_angle(math.atan2(point[1] - pose.y, point[0] - pose.x) - pose.theta)
