"""Compiled inner loops of the map updates (numba), called once per robot per tick.

Each kernel is the plain loop that the equations describe, run over a tile-aligned window
of a layer; `swarm.maps` prepares the window and the geometry. The numpy forms of the same
updates cost about 2-3x more at the paper's sizes (181 beams, an 8 m half-disc of 0.1 m
cells). Compiled code is cached on disk beside this file (first use: ~2 s; `make` warms it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def deposit(vals, stamp, change, di, dj, ox, oy, ix_off, iy_off, rel_x, rel_y, hc, hs, rd2,
            ranges, a0, da, t, tau0, keep, delta, inv_sigma2):  # pragma: no cover - compiled
    """Equations 3-6 on the cells of L_t (front half-disc of R_D, cut by the laser).

    vals/stamp/change: the window's tau, last-write tick and |change| (updated in place);
    (di, dj, ox, oy): disc cell offsets and their centre offsets [m]; (ix_off, iy_off): the
    robot's cell in window coordinates; (rel_x, rel_y): the robot's cell corner minus its
    position [m]; (hc, hs): cos/sin of its heading.
    """
    nb = ranges.shape[0]
    for n in range(di.shape[0]):
        dx = ox[n] + rel_x
        dy = oy[n] + rel_y
        ahead = dx * hc + dy * hs
        if ahead < 0.0:
            continue
        d2 = dx * dx + dy * dy
        if d2 > rd2:
            continue
        bearing = math.atan2(dy * hc - dx * hs, ahead)
        b = int(np.rint((bearing - a0) / da))
        if b < 0:
            b = 0
        elif b >= nb:
            b = nb - 1
        r = ranges[b]
        if d2 > r * r:
            continue
        y = dj[n] + iy_off
        x = di[n] + ix_off
        raw = vals[y, x]
        if math.isnan(raw):
            old = tau0
        else:
            lag = (t - 1) - stamp[y, x]
            old = raw * keep ** lag if lag > 0 else raw
        new = old * keep + (1.0 - old) * (delta * math.exp(-d2 * inv_sigma2))
        vals[y, x] = new
        stamp[y, x] = t
        change[y, x] = abs(new - old)


@njit(cache=True, nogil=True)
def scan(view, change, mark, ox, oy, cos, sin, reach, hit, steps, l_free, l_occ, l_max
         ):  # pragma: no cover - compiled
    """Inverse sensor model: log-odds l_free on every cell a beam crosses before its end,
    l_occ on the cell of each hit; each cell updated once per scan, a hit winning.

    view/change: the window's log-odds and |change| (in place); mark: int8 scratch of the
    window's shape, all zero (left all zero); (ox, oy): the robot in window cell units;
    reach: each beam's length in cells; hit: whether the beam ended on an obstacle.
    """
    h, w = view.shape
    nbeams = cos.shape[0]
    touched_y = np.empty(nbeams * steps.shape[0] + nbeams, dtype=np.int64)
    touched_x = np.empty_like(touched_y)
    n = 0
    for b in range(nbeams):
        if hit[b]:
            x = int(math.floor(ox + reach[b] * cos[b]))
            y = int(math.floor(oy + reach[b] * sin[b]))
            if 0 <= x < w and 0 <= y < h and mark[y, x] != 2:
                if mark[y, x] == 0:
                    touched_y[n] = y
                    touched_x[n] = x
                    n += 1
                mark[y, x] = 2
    for b in range(nbeams):
        for k in range(steps.shape[0]):
            u = steps[k]
            if u >= reach[b]:
                break
            x = int(ox + u * cos[b])  # the window keeps samples non-negative: a floor
            y = int(oy + u * sin[b])
            if mark[y, x] == 0:
                mark[y, x] = 1
                touched_y[n] = y
                touched_x[n] = x
                n += 1
    for i in range(n):
        y = touched_y[i]
        x = touched_x[i]
        old = view[y, x]
        if mark[y, x] == 2:
            new = min(old + l_occ, l_max)
        else:
            new = max(old + l_free, -l_max)
        view[y, x] = new
        change[y, x] = abs(new - old)
        mark[y, x] = 0


def warm_up() -> None:
    """Compile (or load from the cache) every kernel once, e.g. right after installing."""
    from swarm.geometry import Pose2D
    from swarm.maps import RobotMap, beam_angles
    from swarm.settings import Settings

    s = Settings()
    m = RobotMap(s)
    angles = beam_angles(s)
    ranges = np.full(angles.size, 5.0)
    for t in range(2):
        pose = Pose2D(1.0 + t, 1.0, 0.3 * t)
        m.occupancy.update_from_scan(pose, ranges, angles)
        m.pheromone.deposit(t, pose, ranges, angles)


if __name__ == "__main__":
    warm_up()
