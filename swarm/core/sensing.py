"""Sensor models of the world server, as pure functions: rendezvous and odometry.

Rendezvous (docs/design.md, maps): when two alive robots are within the radio radius R_C,
robot i gets the range d and the bearing b_ij of j in i's body frame, and j gets b_ji.
Odometry: each robot's pose in its own map frame M_k (origin = its true start pose),
exact with noise off, integrated from noisy increments with noise on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.messages import Neighbour


def rendezvous(poses: dict[int, Pose2D], alive: set[int], radius: float,
               rng: np.random.Generator | None = None, range_noise: float = 0.0,
               bearing_noise: float = 0.0) -> dict[int, tuple[Neighbour, ...]]:
    """Neighbours of every alive robot, ascending id; noise drawn in a fixed order."""
    ids = sorted(k for k in poses if k in alive)
    out: dict[int, list[Neighbour]] = {k: [] for k in ids}
    noisy = rng is not None and (range_noise > 0 or bearing_noise > 0)
    # this runs for every pair of every tick: `wrap_angle` inlined, the poses read once
    pi, tau = math.pi, 2.0 * math.pi
    hypot, atan2 = math.hypot, math.atan2
    at = [poses[k] for k in ids]
    for a_i, i in enumerate(ids):
        xi, yi, thi = at[a_i]
        mine = out[i]
        for a_j in range(a_i + 1, len(ids)):
            xj, yj, thj = at[a_j]
            dx, dy = xj - xi, yj - yi
            d = hypot(dx, dy)
            if d > radius:
                continue
            j = ids[a_j]
            b_ij = (atan2(dy, dx) - thi + pi) % tau - pi
            if b_ij >= pi:
                b_ij = -pi
            b_ji = (atan2(-dy, -dx) - thj + pi) % tau - pi
            if b_ji >= pi:
                b_ji = -pi
            if noisy:
                assert rng is not None
                d = max(0.0, d + rng.normal(0.0, range_noise))
                b_ij = wrap_angle(b_ij + rng.normal(0.0, bearing_noise))
                b_ji = wrap_angle(b_ji + rng.normal(0.0, bearing_noise))
            mine.append(Neighbour(j, d, b_ij))
            out[j].append(Neighbour(i, d, b_ji))
    # each list is in ascending id already: the lower ids' rounds came first, then its own
    return {k: tuple(v) for k, v in out.items()}


def radio_links(poses: dict[int, Pose2D], alive: set[int], radius: float) -> list[tuple[int, int]]:
    """Pairs (i < j) of alive robots within the radio radius."""
    ids = sorted(k for k in poses if k in alive)
    at = [(poses[k].x, poses[k].y) for k in ids]
    hypot = math.hypot
    return [(i, ids[b]) for a, i in enumerate(ids) for b in range(a + 1, len(ids))
            if hypot(at[b][0] - at[a][0], at[b][1] - at[a][1]) <= radius]


@dataclass
class Odometry:
    """A robot's pose estimate in its own map frame, from its true motion."""

    start: Pose2D  # true start pose in W
    estimate: Pose2D = Pose2D(0.0, 0.0, 0.0)
    last_true: Pose2D | None = None

    def update(self, true_pose: Pose2D, rng: np.random.Generator | None = None,
               noise: float = 0.0) -> Pose2D:
        """Advance by the true increment since the last call (noisy when noise > 0)."""
        if self.last_true is None or rng is None or noise <= 0:
            self.last_true = true_pose
            self.estimate = self.start.inverse() * true_pose
            return self.estimate
        inc = self.last_true.inverse() * true_pose  # motion in the old body frame
        dist = math.hypot(inc.x, inc.y)
        noisy = Pose2D(inc.x + rng.normal(0.0, noise * dist + 1e-12),
                       inc.y + rng.normal(0.0, noise * dist + 1e-12),
                       wrap_angle(inc.theta + rng.normal(0.0, noise * (abs(inc.theta) + dist)
                                                         + 1e-12)))
        self.estimate = self.estimate * noisy
        self.last_true = true_pose
        return self.estimate
