"""The vectorised numpy forms of the compiled kernels (`swarm.core.kernels`), as they were
before the kernels replaced them: the tests check that both give the same maps.

Each takes the object the method belonged to as its first argument."""

from __future__ import annotations

import math

import numpy as np

from swarm.core.geometry import Pose2D
from swarm.core.grid import TileGrid
from swarm.core.integration import PeerLayer, assemble, fuse_occupancy
from swarm.core.tiles import by_layer
from swarm.core.world import _COLINEAR, _U_EPS


def decay(pm, lag: np.ndarray) -> np.ndarray:
    lag = np.maximum(lag, 0)
    top = int(lag.max()) if lag.size else 0
    if top <= 4096:
        return (pm.keep ** np.arange(top + 1, dtype=np.float64))[lag]
    return pm.keep ** lag


def update_from_scan(self, pose: Pose2D, ranges: np.ndarray, angles: np.ndarray) -> None:
    """Inverse sensor model over one scan taken at `pose` (map frame)."""
    s, g = self.settings, self.grid
    c = g.cell_size
    rmax = s.laser_range
    ranges = np.minimum(np.asarray(ranges, dtype=np.float64), rmax)  # decoded: finite, >= 0
    n = int(math.ceil(rmax / c)) + 1
    ix, iy = int(math.floor(pose.x / c)), int(math.floor(pose.y / c))
    rows, cols, wx0, wy0 = g.window(ix - n, iy - n, ix + n, iy + n)
    h, w = rows.stop - rows.start, cols.stop - cols.start
    ang = pose.theta + np.asarray(angles, dtype=np.float64)
    cos, sin = np.cos(ang), np.sin(ang)
    # samples every cell along each beam, in cell units relative to the window; the
    # truncating cast is a floor because the window keeps every sample non-negative
    u = self._steps
    along = u[None, :] < (ranges / c)[:, None]
    ox, oy = pose.x / c - wx0, pose.y / c - wy0
    flat = (oy + np.outer(sin, u)).astype(np.intp) * w + (ox + np.outer(cos, u)).astype(np.intp)
    free = np.zeros(h * w, dtype=bool)
    free[flat[along]] = True
    hit = ranges < rmax - 1e-9
    rh = ranges[hit] / c
    occ_idx = (np.floor(oy + rh * sin[hit]).astype(np.intp) * w
               + np.floor(ox + rh * cos[hit]).astype(np.intp))
    free[occ_idx] = False
    free_idx = np.flatnonzero(free)
    win = g.data[rows, cols]
    fr, fc = np.divmod(free_idx, w)
    orr, occ_c = np.divmod(occ_idx, w)
    old_free = win[fr, fc]
    new_free = np.maximum(old_free + np.float32(s.l_free), np.float32(-s.l_max))
    old_occ = win[orr, occ_c]
    new_occ = np.minimum(old_occ + np.float32(s.l_occ), np.float32(s.l_max))
    win[fr, fc] = new_free
    win[orr, occ_c] = new_occ
    change = np.zeros(h * w, dtype=np.float32)  # saturated cells do not make a tile new
    change[free_idx] = np.abs(new_free - old_free)
    change[occ_idx] = np.abs(new_occ - old_occ)
    g.note_change(rows, cols, change.reshape(h, w))


def deposit(self, t: int, pose: Pose2D, ranges: np.ndarray, angles: np.ndarray) -> None:
    """Equations 3-6 over the sensed area L_t; walls at laser hits get `obstacle_tau`.

    The map holds values at tick t-1 before and at tick t after: every cell of L_t
    becomes tau(t) = tau(t-1) (1 - rho) + (1 - tau(t-1)) Gamma, Gamma = delta
    exp(-|q - q_k|^2 / sigma^2); every other cell evaporates lazily (its stamp stays).
    L_t is the front half-disc of radius R_D, cut by what the laser sees.
    """
    s = self.settings
    c = self.grid.cell_size
    rd = s.sense_radius
    n = int(math.ceil(rd / c)) + 1
    ix, iy = int(math.floor(pose.x / c)), int(math.floor(pose.y / c))
    rows, cols, wx0, wy0 = self.window(ix - n, iy - n, ix + n, iy + n)
    h, w = rows.stop - rows.start, cols.stop - cols.start
    vals = self.grid.data[rows, cols]
    stamp = self.stamp.data[rows, cols]
    # the cells of the disc around the robot, relative to the robot [m]
    di, dj, ox, oy = self._disc()
    hc, hs = math.cos(pose.theta), math.sin(pose.theta)
    dx = ox + (ix * c - pose.x)
    dy = oy + (iy * c - pose.y)
    ahead = dx * hc + dy * hs  # [m] along the heading
    d2 = dx * dx + dy * dy
    sel = np.flatnonzero((ahead >= 0.0) & (d2 <= rd * rd))  # the front half-disc
    dx, dy, d2, ahead = dx[sel], dy[sel], d2[sel], ahead[sel]
    bearing = np.arctan2(dy * hc - dx * hs, ahead)  # body frame [rad]
    ranges = np.minimum(np.asarray(ranges, dtype=np.float64), s.laser_range)
    angles = np.asarray(angles, dtype=np.float64)
    a0, da = angles[0], (angles[-1] - angles[0]) / (len(angles) - 1)
    beam = np.rint((bearing - a0) / da).astype(np.intp)
    np.clip(beam, 0, len(angles) - 1, out=beam)
    seen = np.flatnonzero(d2 <= ranges[beam] ** 2)
    cells = sel[seen]
    qy = dj[cells] + (iy - wy0)
    qx = di[cells] + (ix - wx0)
    d2 = d2[seen]
    raw = vals[qy, qx]
    old = np.where(np.isnan(raw), s.tau0, raw * decay(self, (t - 1) - stamp[qy, qx]))
    gamma = s.delta * np.exp(-d2 / (s.sigma * s.sigma))
    new = old * self.keep + (1.0 - old) * gamma
    vals[qy, qx] = new
    stamp[qy, qx] = t
    delta = np.zeros((h, w), dtype=np.float32)
    delta[qy, qx] = np.abs(new - old)
    # laser hits: cells that hold a wall are marked as strong pheromone (walls repel)
    hit = ranges < s.laser_range - 1e-9
    ang = pose.theta + angles[hit]
    hx = np.floor((pose.x + ranges[hit] * np.cos(ang)) / c).astype(np.intp) - wx0
    hy = np.floor((pose.y + ranges[hit] * np.sin(ang)) / c).astype(np.intp) - wy0
    ok = (hx >= 0) & (hy >= 0) & (hx < w) & (hy < h)
    hx, hy = hx[ok], hy[ok]
    raw = vals[hy, hx]
    before = np.where(np.isnan(raw), s.tau0, raw * decay(self, t - stamp[hy, hx]))
    vals[hy, hx] = s.obstacle_tau
    stamp[hy, hx] = t
    delta[hy, hx] = np.abs(s.obstacle_tau - before)
    self.grid.note_change(rows, cols, delta)


def value_at(pm, ix: np.ndarray, iy: np.ndarray, t: int) -> np.ndarray:
    v = pm.grid.get(ix, iy)
    st = pm.stamp.get(ix, iy)
    return np.where(np.isnan(v), pm.settings.tau0, v * decay(pm, t - st))


def warp(grid: TileGrid, peer: PeerLayer, transform: Pose2D
         ) -> tuple[slice, slice, np.ndarray, np.ndarray]:
    """Resample a peer layer into `grid`'s frame (nearest cell, inverse mapping).

    Returns the tile-aligned window of `grid` that the peer layer covers, the peer's
    values on that window and a mask of the cells where the peer had a value.
    """
    c = grid.cell_size
    h, w = peer.data.shape
    corners = np.array([[peer.ix0, peer.iy0], [peer.ix0 + w, peer.iy0],
                        [peer.ix0, peer.iy0 + h], [peer.ix0 + w, peer.iy0 + h]],
                       dtype=np.float64) * c
    mine = transform.apply(corners)
    lo = np.floor(mine.min(axis=0) / c).astype(int) - 1
    hi = np.floor(mine.max(axis=0) / c).astype(int) + 1
    rows, cols, wx0, wy0 = grid.window(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
    wh, ww = rows.stop - rows.start, cols.stop - cols.start
    inv = transform.inverse()
    ci, si = math.cos(inv.theta), math.sin(inv.theta)
    cx = (wx0 + np.arange(ww) + 0.5) * c
    cy = (wy0 + np.arange(wh) + 0.5) * c
    px = inv.x + ci * cx[None, :] - si * cy[:, None]
    py = inv.y + si * cx[None, :] + ci * cy[:, None]
    jx = np.floor(px / c).astype(np.int64) - peer.ix0
    jy = np.floor(py / c).astype(np.int64) - peer.iy0
    inside = (jx >= 0) & (jy >= 0) & (jx < w) & (jy < h)
    jx = np.where(inside, jx, 0)
    jy = np.where(inside, jy, 0)
    vals = peer.data[jy, jx]
    mask = inside & peer.known[jy, jx]
    return rows, cols, vals, mask



def ray_cast(
    walls: np.ndarray,
    origins: np.ndarray,
    angles: np.ndarray,
    max_range: float,
    circles: np.ndarray | None = None,
) -> np.ndarray:
    """Distance [m] along each ray to the first segment or disc it hits, else max_range.

    walls (m, 4) segments; origins (n, 2) and angles (n,) [rad] give one ray per row;
    circles (k, 3) discs x, y, r, of which a disc containing a ray's origin is ignored for
    that ray (a robot's own body). A ray starting on a segment reads 0. Exact and
    vectorised over rays x segments.
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    ang = np.asarray(angles, dtype=np.float64).reshape(-1)
    if len(o) != len(ang):
        raise ValueError(f"{len(o)} origins but {len(ang)} angles")
    # arrays are laid out (segments or discs, rays): numpy reduces over axis 0 far faster
    dx, dy = np.cos(ang), np.sin(ang)  # (n,) unit directions
    px, py = o[:, 0], o[:, 1]
    best = np.full(len(o), float(max_range))

    seg = np.asarray(walls, dtype=np.float64).reshape(-1, 4)
    if len(seg):
        ax, ay = seg[:, 0:1], seg[:, 1:2]
        ex, ey = seg[:, 2:3] - ax, seg[:, 3:4] - ay  # (m, 1) segment vectors
        wx, wy = ax - px, ay - py  # (m, n) ray origin -> segment start
        # p + t d = a + u e  =>  t = (w x e) / (d x e),  u = (w x d) / (d x e)
        den = dx * ey - dy * ex
        u_num = wx * dy - wy * dx  # also the signed offset of a from the ray's line
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            t = (wx * ey - wy * ex) / den
            u = u_num / den
        hit = (t >= 0.0) & (u >= -_U_EPS) & (u <= 1.0 + _U_EPS)
        dist = np.where(hit, t, np.inf)
        # a ray along its segment's line (both ends within _COLINEAR of it) meets the
        # nearest part of the segment ahead; (w + e) x d = u_num - den is the end's offset
        near = np.abs(u_num) <= _COLINEAR
        if near.any():
            colinear = near & (np.abs(u_num - den) <= _COLINEAR)
            ta = wx * dx + wy * dy
            tb = ta + (ex * dx + ey * dy)
            lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
            dist = np.where(colinear & (hi >= 0.0), np.maximum(lo, 0.0), dist)
        best = np.minimum(best, dist.min(axis=0))

    if circles is not None:
        c = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        if len(c):
            fx, fy = px - c[:, 0:1], py - c[:, 1:2]  # (k, n) disc centre -> ray origin
            b = fx * dx + fy * dy
            cc = fx * fx + fy * fy - c[:, 2:3] ** 2  # > 0: origin outside the disc
            disc = b * b - cc
            with np.errstate(invalid="ignore"):
                t = -b - np.sqrt(disc)
            hit = (cc > 0.0) & (disc >= 0.0) & (t >= 0.0)
            best = np.minimum(best, np.where(hit, t, np.inf).min(axis=0))
    return best




def materialize(pm, rows: slice, cols: slice, t: int) -> np.ndarray:
    """Bring a window's stored pheromone values to tick t (numpy)."""
    vals = pm.grid.data[rows, cols]
    st = pm.stamp.data[rows, cols]
    lag = t - st
    if np.any(lag):
        vals *= pm.decay(lag)
        st[...] = t
    return vals


def merge_tiles(robot, peer_tiles: list, transform: Pose2D) -> dict[str, int]:
    """Warp a peer's tiles into `robot`'s frame and fuse, layer by layer (numpy)."""
    tiles = by_layer(peer_tiles)
    s = robot.settings
    changed: dict[str, int] = {}
    tc = s.tile_cells
    occ = assemble(tiles.get("occupancy", []), tc, 0.0, np.dtype(np.float32))
    if occ is not None:
        occ.known &= occ.data != 0
        g = robot.occupancy.grid
        rows, cols, vals, mask = warp(g, occ, transform)
        view = g.data[rows, cols]
        fused = fuse_occupancy(view[mask], vals[mask], "max" if s.fusion == "max" else "average",
                               s.l_max)
        change = np.zeros(mask.shape, dtype=np.float32)
        change[mask] = np.abs(fused - view[mask])
        view[mask] = fused
        g.note_change(rows, cols, change)
        changed["occupancy"] = int(np.count_nonzero(change))
    ph = assemble(tiles.get("pheromone", []), tc, np.nan, np.dtype(np.float64))
    if ph is not None:
        ph.known &= ~np.isnan(ph.data)
        pm = robot.pheromone
        rows, cols, vals, mask = warp(pm.grid, ph, transform)
        pm.stamp.match_layout(pm.grid)
        view = materialize(pm, rows, cols, robot.time)
        cur = view[mask]
        theirs = vals[mask]
        both = {"mean": 0.5 * (cur + theirs), "max": np.maximum(cur, theirs),
                "own": cur}[s.pheromone_fusion]
        fused = np.where(np.isnan(cur), theirs, both)
        change = np.zeros(mask.shape, dtype=np.float64)
        change[mask] = np.where(np.isnan(cur), np.inf, np.abs(fused - cur))
        view[mask] = fused
        pm.grid.note_change(rows, cols, change)
        changed["pheromone"] = int(np.count_nonzero(change))
    tr = assemble(tiles.get("trace", []), tc, 0, np.dtype(np.uint8))
    if tr is not None:
        tr.known &= tr.data != 0
        g = robot.trace.grid
        rows, cols, vals, mask = warp(g, tr, transform)
        view = g.data[rows, cols]
        hit = mask & (view == 0)
        view[hit] = 1
        g.touch(rows, cols, hit)
        changed["trace"] = int(hit.sum())
    return changed


def note_blocks(grid: TileGrid, rows: slice, cols: slice, blocks: np.ndarray) -> None:
    """`TileGrid.note_blocks` in numpy (replaced by `kernels.note_blocks`)."""
    tc = grid.tile_cells
    tr = slice(rows.start // tc, rows.stop // tc)
    tcs = slice(cols.start // tc, cols.stop // tc)
    pend = grid.pending[tr, tcs]
    pend += blocks
    due = (blocks > 0) & ((pend >= grid.epsilon) | ~grid.allocated[tr, tcs])
    pend[due] = 0.0
    grid.allocated[tr, tcs] |= due
    grid.version[tr, tcs] += due
