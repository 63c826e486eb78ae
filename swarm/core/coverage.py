"""What each robot's own laser has seen of the true free area, tick by tick.

A scan taken at a robot's true pose marks the cells at (k + 1/2) cells along each beam,
short of its range: the cells the robot's own inverse sensor model marks free (the same
compiled kernel), but on the true raster and at the true pose. The area counted is the true free cells connected
(4-neighbours) to the start region; a marked cell outside it is ignored. For each robot
and each cell the first tick it was seen is kept, from which every figure of the field's
exploration metrics (`swarm/runlog/field_metrics.py`) follows.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.core import kernels
from swarm.core.world import GroundTruth, World

__all__ = ["Coverage", "explorable", "first_reached"]

NEVER = np.iinfo(np.int32).max  # first-seen tick of a cell never seen


def explorable(world: World, truth: GroundTruth) -> np.ndarray:
    """bool [iy, ix]: the true free cells 4-connected to the world's start region."""
    # here, not at the top: scipy loads numpy.random and with it OpenSSL's libcrypto,
    # which `swarm agent` keeps out of its process
    from scipy import ndimage

    labels, _ = ndimage.label(truth.free)
    x0, y0, x1, y1 = world.start
    c = truth.cell_size
    rows, cols = truth.shape
    region = labels[max(0, math.floor(y0 / c)):min(rows, math.ceil(y1 / c)),
                    max(0, math.floor(x0 / c)):min(cols, math.ceil(x1 / c))]
    ids = np.unique(region[region > 0])
    return np.isin(labels, ids) & truth.free


def first_reached(counts: np.ndarray, total: int, fraction: float) -> int | None:
    """First index at which the running sum of `counts` reaches fraction * total."""
    if total <= 0:
        return None
    done = np.flatnonzero(np.cumsum(counts) >= fraction * total - 1e-9)
    return int(done[0]) if len(done) else None


class Coverage:
    """First tick at which each robot's laser saw each explorable cell."""

    def __init__(self, truth: GroundTruth, area: np.ndarray, angles: np.ndarray,
                 max_range: float, robots: int) -> None:
        self.cell = truth.cell_size
        self.shape = truth.shape
        self.area = np.asarray(area, dtype=bool).reshape(self.shape)
        self.angles = np.asarray(angles, dtype=np.float64)
        self.max_range = float(max_range)
        # the robot's own scan update's steps [cells], and a window that holds every one
        self.steps = np.arange(math.ceil(max_range / self.cell)) + 0.5
        self.reach = math.ceil(max_range / self.cell) + 1
        self.no_hits = np.zeros(len(self.angles), dtype=bool)
        self.first = np.full((robots, *self.shape), NEVER, dtype=np.int32)

    @property
    def free_cells(self) -> int:
        return int(self.area.sum())

    def add(self, robot: int, t: int, pose: tuple[float, float, float],
            ranges: np.ndarray) -> None:
        """A scan of robot `robot` at tick t, taken at its true pose (x, y, theta) in W."""
        if not 0 <= robot < len(self.first):
            raise ValueError(f"robot {robot} out of range 0..{len(self.first) - 1}")
        r = np.asarray(ranges, dtype=np.float64)
        if r.shape != self.angles.shape:
            raise ValueError(f"a scan has {r.size} ranges, the laser {self.angles.size} beams")
        x, y, theta = (float(v) for v in pose)
        c, n = self.cell, self.reach
        ix, iy = math.floor(x / c), math.floor(y / c)
        size = 2 * n + 1
        win = np.zeros((size, size), dtype=np.float32)
        ang = theta + self.angles
        # the robot's own inverse sensor model, marking free cells -1 and no hits
        kernels.scan_update(win, x / c - (ix - n), y / c - (iy - n), np.cos(ang), np.sin(ang),
                            self.steps, np.minimum(r, self.max_range) / c, self.no_hits,
                            np.float32(-1.0), np.float32(0.0), np.float32(1.0), size)
        rows, cols = self.shape
        r0, c0 = iy - n, ix - n
        rs, re, cs, ce = max(r0, 0), min(r0 + size, rows), max(c0, 0), min(c0 + size, cols)
        if rs >= re or cs >= ce:
            return
        seen = win[rs - r0:re - r0, cs - c0:ce - c0] < 0
        seen &= self.area[rs:re, cs:ce]
        view = self.first[robot, rs:re, cs:ce]
        seen &= view > t  # the cells this scan is the first to see
        np.copyto(view, np.int32(t), where=seen)

    def seen_by(self, t: int) -> np.ndarray:
        """(robots,) fraction of the explorable area each robot had seen by tick t."""
        n = self.free_cells
        seen = (self.first <= t).reshape(len(self.first), -1).sum(axis=1)
        return seen / n if n else np.zeros(len(self.first))

    def team_counts(self, ticks: int) -> np.ndarray:
        """(ticks,) cells first seen by the team (any robot) at each tick."""
        team = self.first.min(axis=0).reshape(-1)
        team = team[team < ticks]
        return np.bincount(team, minlength=ticks)[:ticks]
