"""Map integration from rendezvous measurements (paper Algorithm 1, equations 7-10).

Two robots i and j within the radio radius measure each other: i senses j at range d and
bearing b_ij in i's body frame, j senses i at bearing b_ji in j's body frame, and they swap
poses (each in its own map frame) in their shares. From these, `frame_transform` gives
T(M_i <- M_j); `merge_tiles` warps j's tiles into M_i and fuses them cell by cell.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from swarm.core import kernels
from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.grid import TileGrid
from swarm.core.maps import LAYERS, RobotMap
from swarm.core.receive import PeerCodes, code_values
from swarm.core.settings import Settings
from swarm.core.tiles import Tile, by_layer


def frame_transform(pose_i: Pose2D, pose_j: Pose2D, distance: float,
                    bearing_ij: float, bearing_ji: float) -> Pose2D:
    """T(M_i <- M_j) from both poses (each in its own map frame) and the rendezvous.

    The pose of j in M_i is i's pose moved by d along i's observed bearing, facing back
    along j's observed bearing: heading theta_i + b_ij + pi - b_ji. Composing it with the
    inverse of j's pose in M_j maps any point of M_j into M_i.
    """
    look = pose_i.theta + bearing_ij
    pose_j_in_i = Pose2D(
        pose_i.x + distance * math.cos(look),
        pose_i.y + distance * math.sin(look),
        wrap_angle(look + math.pi - bearing_ji),
    )
    return pose_j_in_i * pose_j.inverse()


@dataclass
class IntegrationSchedule:
    """Algorithm 1's bookkeeping: when robot i last integrated each peer j."""

    itbegin_threshold: int
    it_interval: int
    last: dict[int, int] = field(default_factory=dict)

    @classmethod
    def from_settings(cls, s: Settings) -> IntegrationSchedule:
        """The schedule of the settings' `itbegin_threshold` and `it_interval`."""
        return cls(s.itbegin_threshold, s.it_interval)

    def eligible(self, t: int, peer: int) -> bool:
        """True when iteration t may integrate `peer` (t >= itbegin, gap > it_interval)."""
        if t < self.itbegin_threshold:
            return False
        last = self.last.get(peer)
        return last is None or t - last > self.it_interval

    def record(self, t: int, peer: int) -> None:
        """Note that iteration t integrated `peer`, which starts its interval again."""
        self.last[peer] = t


@dataclass(frozen=True)
class SharePlan:
    """Who sends a share to whom at one tick: `share_to[k]` and `await_from[k]`."""

    share_to: dict[int, tuple[int, ...]]
    await_from: dict[int, tuple[int, ...]]


_robot_of = operator.attrgetter("robot")


def plan_shares(t: int, neighbours: dict[int, tuple], schedules: dict[int, IntegrationSchedule],
                radius: float) -> SharePlan:
    """Algorithm 1's share schedule for the whole swarm at tick t (the world keeps it).

    Robot k sends to each neighbour j it measures within `radius` once `schedules[k]` says
    j is due (from itbegin_threshold on, more than it_interval ticks after the last share
    to j), ascending id; j then waits for exactly those. Recording happens here, so a call
    is one tick. One owner of the bookkeeping means that no two robots' copies have to
    agree: a restarted robot simply follows the plan it is sent.
    """
    share_to: dict[int, tuple[int, ...]] = {}
    await_from: dict[int, list[int]] = {k: [] for k in neighbours}
    for k in sorted(neighbours):
        sched = schedules[k]
        to = []
        if t >= sched.itbegin_threshold:  # before it, no peer is eligible
            # `eligible` and `record` inlined: this runs for every pair of every tick
            last, gap = sched.last, sched.it_interval
            for n in sorted(neighbours[k], key=_robot_of):
                j = n.robot
                if j == k or n.range > radius or j not in neighbours:
                    continue
                before = last.get(j)
                if before is not None and t - before <= gap:
                    continue
                last[j] = t
                to.append(j)
        share_to[k] = tuple(to)
        for j in to:
            await_from[j].append(k)
    return SharePlan(share_to, {k: tuple(sorted(v)) for k, v in await_from.items()})


# -- warping --------------------------------------------------------------------------

@dataclass
class PeerLayer:
    """A peer's tiles of one layer, assembled into one dense array in the peer's frame."""

    data: np.ndarray  # [iy, ix]
    known: np.ndarray  # bool, same shape
    ix0: int  # peer cell index of data[0, 0]
    iy0: int


def assemble(tiles: list[Tile], tile_cells: int, fill: float, dtype: np.dtype
             ) -> PeerLayer | None:
    """Dense peer layer from one layer's tiles; cells of absent tiles are unknown."""
    if not tiles:
        return None
    txs = [t.tx for t in tiles]
    tys = [t.ty for t in tiles]
    tx0, ty0 = min(txs), min(tys)
    w = (max(txs) - tx0 + 1) * tile_cells
    h = (max(tys) - ty0 + 1) * tile_cells
    data = np.full((h, w), fill, dtype=dtype)
    present = np.zeros((h, w), dtype=bool)
    for _, tx, ty, vals in tiles:
        r, c = (ty - ty0) * tile_cells, (tx - tx0) * tile_cells
        data[r:r + tile_cells, c:c + tile_cells] = vals
        present[r:r + tile_cells, c:c + tile_cells] = True
    return PeerLayer(data, present, tx0 * tile_cells, ty0 * tile_cells)


def _peer_window(grid: TileGrid, peer: PeerLayer, transform: Pose2D
                 ) -> tuple[slice, slice, int, int, tuple[float, float, float, float]]:
    """The tile-aligned window of `grid` that a peer layer covers under `transform` (the
    grid grows to hold it) and the inverse transform as (x, y, cos, sin)."""
    h, w = peer.data.shape
    return _box_window(grid, peer.ix0, peer.iy0, w, h, transform)


def _box_window(grid: TileGrid, ix0: int, iy0: int, w: int, h: int, transform: Pose2D
                ) -> tuple[slice, slice, int, int, tuple[float, float, float, float]]:
    """`_peer_window` of a peer's box of w x h cells from its cell (ix0, iy0)."""
    c = grid.cell_size
    # the box's corners in this frame: `transform.apply`'s operations in its order, on
    # four points (numpy's fixed cost per call is most of it on so few)
    x0, x1, y0, y1 = float(ix0) * c, float(ix0 + w) * c, float(iy0) * c, float(iy0 + h) * c
    co, si = math.cos(transform.theta), math.sin(transform.theta)
    xs = [transform.x + co * x - si * y for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1))]
    ys = [transform.y + si * x + co * y for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1))]
    rows, cols, wx0, wy0 = grid.window(math.floor(min(xs) / c) - 1, math.floor(min(ys) / c) - 1,
                                       math.floor(max(xs) / c) + 1, math.floor(max(ys) / c) + 1)
    inv = transform.inverse()
    return rows, cols, wx0, wy0, (inv.x, inv.y, math.cos(inv.theta), math.sin(inv.theta))


def warp(grid: TileGrid, peer: PeerLayer, transform: Pose2D
         ) -> tuple[slice, slice, np.ndarray, np.ndarray]:
    """Resample a peer layer into `grid`'s frame (nearest cell, inverse mapping).

    Returns the tile-aligned window of `grid` that the peer layer covers, the peer's
    values on that window and a mask of the cells where the peer had a value. (The merge
    does this and the fusion in one pass, `kernels.merge_*`; this form is for tools.)
    """
    rows, cols, wx0, wy0, (tx, ty, ci, si) = _peer_window(grid, peer, transform)
    h, w = peer.data.shape
    wh, ww = rows.stop - rows.start, cols.stop - cols.start
    idx = kernels.warp_index(tx, ty, ci, si, grid.cell_size, wx0, wy0, wh, ww, peer.ix0,
                             peer.iy0, w, h)
    inside = idx >= 0
    idx[~inside] = 0
    vals = peer.data.reshape(-1)[idx]
    mask = inside & peer.known.reshape(-1)[idx]
    return rows, cols, vals, mask


# -- fusion -----------------------------------------------------------------------------

def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


PHEROMONE_RULES = ("mean", "max", "own")  # `pheromone_fusion`, as `merge_pheromone` numbers them
KNOWN_EPS = 1e-3  # [log-odds] the smallest evidence a merge leaves on a cell seen by both


def fuse_occupancy(mine: np.ndarray, theirs: np.ndarray, rule: str, l_max: float) -> np.ndarray:
    """Fused log-odds of cells where the peer knows something.

    `average`: the paper's mean of the two occupancy probabilities where both are known,
    the known one where only one is. `max`: the more certain of the two (idempotent, so the
    same evidence merged twice is not counted twice).
    """
    mine64 = mine.astype(np.float64)
    theirs64 = theirs.astype(np.float64)
    if rule == "max":
        out = np.where(np.abs(theirs64) > np.abs(mine64), theirs64, mine64)
    else:
        p = 0.5 * (_sigmoid(mine64) + _sigmoid(theirs64))
        p = np.clip(p, 1e-12, 1 - 1e-12)
        both = np.log(p / (1.0 - p))
        # a cell both robots saw stays known when they disagree completely (p = 0.5 would
        # read as never seen): the least evidence, on this robot's side
        both = np.where(both == 0.0, np.copysign(KNOWN_EPS, mine64), both)
        out = np.where(mine64 == 0, theirs64, both)
    return np.clip(out, -l_max, l_max).astype(mine.dtype)


@dataclass
class MergeStats:
    """What one merge changed: cells per layer whose value changed."""

    changed: dict[str, int] = field(default_factory=dict)


def merge_tiles(robot: RobotMap, peer_tiles: Iterable[Tile], transform: Pose2D) -> MergeStats:
    """Warp a peer's tiles (its frame) into `robot`'s frame with T(M_i <- M_j) and fuse.

    Per layer one compiled pass over the window the peer's tiles cover: each cell takes
    the peer cell its centre maps to (nearest, inverse mapping) and fuses it where the peer
    knows something: occupancy by `fuse_occupancy`'s rule, pheromone by `pheromone_fusion`
    (the mean; the peer's value where this robot has none), trace as the union. Pheromone tiles must hold
    values at `robot.time` (the sender's map time). The numpy form is in
    `tests/reference_impl.py`.
    """
    s = robot.settings
    stats = MergeStats()
    tiles = by_layer(peer_tiles)
    tc = s.tile_cells
    c = s.cell_size

    occ = assemble(tiles.get("occupancy", []), tc, 0.0, np.dtype(np.float32))
    if occ is not None:
        g = robot.occupancy.grid
        rows, cols, wx0, wy0, (tx, ty, ci, si) = _peer_window(g, occ, transform)
        blocks, n = kernels.merge_occupancy(g.data[rows, cols], occ.data, tx, ty, ci, si, c,
                                            wx0, wy0, occ.ix0, occ.iy0, s.fusion == "max",
                                            s.l_max, KNOWN_EPS, tc)
        g.note_blocks(rows, cols, blocks)
        stats.changed["occupancy"] = n

    ph = assemble(tiles.get("pheromone", []), tc, np.nan, np.dtype(np.float64))
    if ph is not None:
        pm = robot.pheromone
        rows, cols, wx0, wy0, (tx, ty, ci, si) = _peer_window(pm.grid, ph, transform)
        pm.stamp.match_layout(pm.grid)
        view = pm.materialize(rows, cols, robot.time)
        blocks, n = kernels.merge_pheromone(view, ph.data, tx, ty, ci, si, c, wx0, wy0,
                                            ph.ix0, ph.iy0, tc,
                                            PHEROMONE_RULES.index(s.pheromone_fusion))
        pm.grid.note_blocks(rows, cols, blocks)
        stats.changed["pheromone"] = n

    tr = assemble(tiles.get("trace", []), tc, 0, np.dtype(np.uint8))
    if tr is not None:
        g = robot.trace.grid
        rows, cols, wx0, wy0, (tx, ty, ci, si) = _peer_window(g, tr, transform)
        blocks, n = kernels.merge_trace(g.data[rows, cols], tr.data, tx, ty, ci, si, c, wx0,
                                        wy0, tr.ix0, tr.iy0, tc)
        g.touch_blocks(rows, cols, blocks)
        stats.changed["trace"] = n
    return stats


# -- the merge of quantised tiles -----------------------------------------------------

def tile_index(keys: list[tuple[int, int]]) -> tuple[np.ndarray, int, int]:
    """Per tile of the box that `keys` (tx, ty) span, its place in `keys` (int32, -1 for
    a tile not among them), and the box's first tile (tx0, ty0)."""
    both = np.array(keys, dtype=np.int64).reshape(len(keys), 2)
    txs, tys = both[:, 0], both[:, 1]
    tx0, ty0 = int(txs.min()), int(tys.min())
    index = np.full((int(tys.max()) - ty0 + 1, int(txs.max()) - tx0 + 1), -1, dtype=np.int32)
    index[tys - ty0, txs - tx0] = np.arange(len(keys), dtype=np.int32)
    return index, tx0, ty0


def merge_codes(robot: RobotMap, peer: PeerCodes, transform: Pose2D) -> MergeStats:
    """`merge_tiles` of a peer's tiles given quantised (`swarm.core.share`'s codes, the
    pheromone's aged to `robot.time`), read in place through a tile index: the same cells
    fused with the same values and arithmetic, so the same map bit for bit."""
    s = robot.settings
    stats = MergeStats()
    tc = s.tile_cells
    c = s.cell_size
    occ_lut, ph_lut = code_values(s.l_max)
    for layer in LAYERS:
        keys, codes = peer.get(layer, ([], None))
        if not keys:
            continue
        index, tx0, ty0 = tile_index(keys)
        px0, py0 = tx0 * tc, ty0 * tc
        g = robot.layer(layer)
        rows, cols, wx0, wy0, (tx, ty, ci, si) = _box_window(
            g, px0, py0, index.shape[1] * tc, index.shape[0] * tc, transform)
        if layer == "occupancy":
            blocks, n = kernels.merge_occupancy_codes(
                g.data[rows, cols], codes, index, occ_lut, tx, ty, ci, si, c, wx0, wy0, px0,
                py0, s.fusion == "max", s.l_max, KNOWN_EPS, tc)
            g.note_blocks(rows, cols, blocks)
        elif layer == "pheromone":
            pm = robot.pheromone
            pm.stamp.match_layout(g)
            view = pm.materialize(rows, cols, robot.time)
            blocks, n = kernels.merge_pheromone_codes(
                view, codes, index, ph_lut, tx, ty, ci, si, c, wx0, wy0, px0, py0, tc,
                PHEROMONE_RULES.index(s.pheromone_fusion))
            g.note_blocks(rows, cols, blocks)
        else:
            blocks, n = kernels.merge_trace_codes(g.data[rows, cols], codes, index, tx, ty, ci,
                                                  si, c, wx0, wy0, px0, py0, tc)
            g.touch_blocks(rows, cols, blocks)
        stats.changed[layer] = n
    return stats
