"""What each robot's own laser has seen of the true free area, tick by tick.

A scan taken at a robot's true pose marks the cells at (k + 1/2) cells along each beam,
short of its range: the cells the robot's own inverse sensor model marks free, but on
the true raster and at the true pose. The area counted is the true free cells connected
(4-neighbours) to the start region; a marked cell outside it is ignored. For each robot
and each cell the first tick it was seen is kept, from which every figure of the field's
exploration metrics (`swarm/runlog/field_metrics.py`) follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from swarm.core.world import GroundTruth, World

__all__ = ["Coverage", "explorable", "first_reached"]

NEVER = np.iinfo(np.int64).max  # first-seen tick of a cell never seen
_BATCH = 64  # scans marked together: one vectorised pass of about a million points


def explorable(world: World, truth: GroundTruth) -> np.ndarray:
    """bool [iy, ix]: the true free cells 4-connected to the world's start region."""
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


@dataclass
class _Pending:
    robot: int
    t: int
    pose: tuple[float, float, float]
    ranges: np.ndarray


class Coverage:
    """First tick at which each robot's laser saw each explorable cell."""

    def __init__(self, truth: GroundTruth, area: np.ndarray, angles: np.ndarray,
                 max_range: float, robots: int) -> None:
        self.cell = truth.cell_size
        self.shape = truth.shape
        self.area = np.asarray(area, dtype=bool).reshape(-1)
        self.angles = np.asarray(angles, dtype=np.float64)
        self.max_range = float(max_range)
        self.steps = (np.arange(math.ceil(max_range / self.cell)) + 0.5) * self.cell
        self.first = np.full((robots, self.area.size), NEVER, dtype=np.int64)
        self._pending: list[_Pending] = []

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
        self._pending.append(_Pending(robot, int(t), pose, r))
        if len(self._pending) >= _BATCH:
            self.flush()

    def flush(self) -> None:
        """Mark every scan added so far."""
        if not self._pending:
            return
        batch, self._pending = self._pending, []
        poses = np.array([p.pose for p in batch], dtype=np.float64)  # (S, 3)
        ranges = np.minimum(np.stack([p.ranges for p in batch]), self.max_range)  # (S, B)
        ang = poses[:, 2:3] + self.angles[None, :]  # (S, B)
        steps = self.steps[None, None, :]
        # every beam's sample points, (S, B, K), as cell indices
        ix = np.floor((poses[:, 0, None, None] + np.cos(ang)[:, :, None] * steps)
                      / self.cell).astype(np.int64)
        iy = np.floor((poses[:, 1, None, None] + np.sin(ang)[:, :, None] * steps)
                      / self.cell).astype(np.int64)
        rows, cols = self.shape
        ok = (steps < ranges[:, :, None]) & (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
        flat = np.where(ok, iy * cols + ix, 0)
        ok &= self.area[flat]
        s_i = np.broadcast_to(np.arange(len(batch))[:, None, None], ok.shape)[ok]
        who = np.array([p.robot for p in batch], dtype=np.int64)[s_i]
        when = np.array([p.t for p in batch], dtype=np.int64)[s_i]
        np.minimum.at(self.first, (who, flat[ok]), when)

    def seen_by(self, t: int) -> np.ndarray:
        """(robots,) fraction of the explorable area each robot had seen by tick t."""
        self.flush()
        n = self.free_cells
        return (self.first <= t).sum(axis=1) / n if n else np.zeros(len(self.first))

    def team_counts(self, ticks: int) -> np.ndarray:
        """(ticks,) cells first seen by the team (any robot) at each tick."""
        self.flush()
        team = self.first.min(axis=0)
        team = team[team < ticks]
        return np.bincount(team, minlength=ticks)[:ticks]
