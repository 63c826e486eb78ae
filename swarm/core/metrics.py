"""Run metrics (docs/design.md, the log): pure functions of map arrays, poses and ground truth.

A robot's map layer arrives as a dense array in its own map frame M_k: `layer[iy, ix]`,
square cells of `cell_size` [m], the lower-left corner of cell (0, 0) at `origin` (x0, y0)
[m] in M_k. The evaluator knows k's true start pose in W, which is T(W <- M_k), and uses it
to compare the map with the world. Nothing here does I/O.

Definitions:
- explored fraction: sectors that contain the centre of some trace cell, over all sectors.
- mapped-sector fraction (the other reading of explored): sectors at least `threshold` of
  whose true free cells the map knows, over all sectors.
- mapped area fraction: true free cells whose centre falls in a known map cell.
- map accuracy: known map cells whose state agrees with ground truth within a tolerance.
- SE (`exploration_time`) and SI (`surveillance_interval`) from a ticks x sectors matrix
  of visits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from swarm.core.geometry import Pose2D
from swarm.core.world import GroundTruth, World

__all__ = [
    "cells_to_world",
    "explored_fraction",
    "explored_sectors",
    "exploration_time",
    "map_accuracy",
    "mapped_area_fraction",
    "mapped_sectors",
    "surveillance_interval",
    "team_explored_fraction",
    "TraceSectors",
]


def _known(occupancy_logodds: np.ndarray) -> np.ndarray:
    """Cells with evidence: log-odds non-zero (NaN, which maps never hold, reads unknown)."""
    lo = np.asarray(occupancy_logodds, dtype=np.float64)
    return np.isfinite(lo) & (lo != 0.0)


def _pose(p: Pose2D | Sequence[float]) -> Pose2D:
    return p if isinstance(p, Pose2D) else Pose2D.from_seq(p)


def cells_to_world(
    shape: tuple[int, ...],
    origin: Sequence[float],
    cell_size: float,
    start_pose: Pose2D | Sequence[float],
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Centres (n, 2) [m] in W of the masked cells (all cells when mask is None), in the
    row-major order of `np.nonzero(mask)`."""
    if mask is None:
        iy, ix = np.indices(shape[:2]).reshape(2, -1)
    else:
        m = np.asarray(mask, dtype=bool)
        if m.shape != tuple(shape[:2]):
            raise ValueError(f"mask shape {m.shape} differs from the layer shape {shape}")
        iy, ix = np.nonzero(m)
    return cell_centres(ix, iy, origin, cell_size, start_pose)


def cell_centres(ix: np.ndarray, iy: np.ndarray, origin: Sequence[float], cell_size: float,
                 start_pose: Pose2D | Sequence[float]) -> np.ndarray:
    """Centres (n, 2) [m] in W of the cells (ix, iy) of a layer whose cell (0, 0) has its
    corner at `origin` in the robot's frame."""
    pts = np.empty((len(ix), 2), dtype=np.float64)
    pts[:, 0] = origin[0] + (ix + 0.5) * cell_size
    pts[:, 1] = origin[1] + (iy + 0.5) * cell_size
    return _pose(start_pose).apply(pts)


def explored_sectors(
    trace: np.ndarray,
    origin: Sequence[float],
    cell_size: float,
    start_pose: Pose2D | Sequence[float],
    world: World,
) -> np.ndarray:
    """Sectors (n_sectors,) bool touched by a trace layer (non-zero cells), mapped to W."""
    mask = np.asarray(trace) != 0
    pts = cells_to_world(mask.shape, origin, cell_size, start_pose, mask)
    sec = world.sector_of(pts)
    touched = np.zeros(world.n_sectors, dtype=bool)
    touched[sec[sec >= 0]] = True
    return touched


def explored_fraction(
    trace: np.ndarray,
    origin: Sequence[float],
    cell_size: float,
    start_pose: Pose2D | Sequence[float],
    world: World,
) -> float:
    """The paper's percentage of exploration of one robot, as a fraction in [0, 1]."""
    return float(explored_sectors(trace, origin, cell_size, start_pose, world).mean())


@dataclass
class TraceSectors:
    """The sectors each trace tile of one robot's map touches, kept from snapshot to
    snapshot: a snapshot changes a few tiles, and a keyframe re-sends mostly tiles that did
    not change, so recomputing the whole layer at each would be wasted work. A tile is
    recomputed when its cells differ from the ones its sectors were computed from. The
    points come from `cell_centres`, counted from the layer box's corner as
    `explored_sectors` does on the dense layer, so the figures are the same to the bit; a
    box whose corner moved recomputes every tile."""

    corner: tuple[int, int] | None = None  # (tx0, ty0) the cached tiles were computed for
    tiles: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)  # -> sectors
    cells: dict[tuple[int, int], bytes] = field(default_factory=dict)  # -> what they came from
    counts: np.ndarray | None = None  # (n_sectors,) how many cached tiles touch each sector
    sectors: np.ndarray | None = None  # (n_sectors,) bool: those touched, as of the last call

    def explored(self, tiles: Mapping[tuple[int, int], np.ndarray], tile_cells: int,
                 cell_size: float, changed: set[tuple[int, int]], keyframe: bool,
                 start: Pose2D, world: World) -> float:
        """The explored fraction of the trace layer whose tiles are `tiles` ((tx, ty) ->
        cells) after a snapshot that sent the tiles `changed` (all: `keyframe`)."""
        if not tiles:
            self.corner, self.tiles, self.cells = None, {}, {}
            self.counts = np.zeros(world.n_sectors, dtype=np.int64)
            self.sectors = self.counts > 0
            return 0.0
        corner = (min(k[0] for k in tiles), min(k[1] for k in tiles))
        if corner != self.corner or self.counts is None:
            self.corner, self.tiles, self.cells, changed = corner, {}, {}, set(tiles)
            self.counts = np.zeros(world.n_sectors, dtype=np.int64)
        elif keyframe:  # every tile is sent again, and those not sent are gone
            changed = set(tiles) | set(self.tiles)
        tc, c = tile_cells, cell_size
        origin = (corner[0] * tc * c, corner[1] * tc * c)
        keys = []
        for key in sorted(changed):
            cells = np.asarray(tiles[key]).tobytes() if key in tiles else None
            if cells is not None and self.cells.get(key) == cells:
                continue  # sent again as it was
            old = self.tiles.pop(key, None)
            if old is not None:
                self.counts -= old
                del self.cells[key]
            if cells is not None:
                keys.append(key)
                self.cells[key] = cells
        if keys:  # every changed tile's cells in one pass (numpy's cost is per call here)
            block = np.stack([np.asarray(tiles[key]) for key in keys])
            who, ly, lx = np.nonzero(block)
            offsets = np.array(keys, dtype=np.int64) - np.array(corner, dtype=np.int64)
            pts = cell_centres(offsets[who, 0] * tc + lx, offsets[who, 1] * tc + ly, origin, c,
                               start)
            sec = world.sector_of(pts)
            ok = sec >= 0
            touched = np.zeros((len(keys), world.n_sectors), dtype=bool)
            touched[who[ok], sec[ok]] = True
            self.tiles.update(zip(keys, touched, strict=True))
            self.counts += touched.sum(axis=0)
        self.sectors = self.counts > 0
        return float(self.sectors.mean())


def team_explored_fraction(per_robot: Sequence[np.ndarray]) -> float:
    """Fraction of sectors explored by at least one robot (0.0 for no robots)."""
    if len(per_robot) == 0:
        return 0.0
    return float(np.logical_or.reduce([np.asarray(s, dtype=bool) for s in per_robot]).mean())


def mapped_area_fraction(
    occupancy_logodds: np.ndarray,
    origin: Sequence[float],
    cell_size: float,
    start_pose: Pose2D | Sequence[float],
    truth: GroundTruth,
) -> float:
    """Fraction of the true free cells of W that the map knows.

    A true free cell counts as known when its centre, taken into M_k, falls in a known map
    cell (|l| > 0). Sampling truth cells into the map, rather than map cells into the
    truth, leaves no aliasing holes when the map grid is rotated against W: a fully known
    map scores 1.0 at any start heading.
    """
    hit = _free_known(occupancy_logodds, origin, cell_size, start_pose, truth)[2]
    return float(hit.mean()) if len(hit) else float("nan")


def mapped_sectors(
    occupancy_logodds: np.ndarray,
    origin: Sequence[float],
    cell_size: float,
    start_pose: Pose2D | Sequence[float],
    truth: GroundTruth,
    n_sectors: int,
    threshold: float,
) -> np.ndarray:
    """Sectors (n_sectors,) bool that the map represents: at least `threshold` (in (0, 1])
    of the sector's true free cells are known, each tested as in `mapped_area_fraction`.
    A sector with no free cell is never represented (nor can it be visited)."""
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    iy, ix, hit = _free_known(occupancy_logodds, origin, cell_size, start_pose, truth)
    sec = truth.sector[iy, ix]
    ok = sec >= 0
    total = np.bincount(sec[ok], minlength=n_sectors)[:n_sectors]
    known = np.bincount(sec[ok][hit[ok]], minlength=n_sectors)[:n_sectors]
    return (total > 0) & (known >= threshold * total)


def _free_known(
    occupancy_logodds: np.ndarray,
    origin: Sequence[float],
    cell_size: float,
    start_pose: Pose2D | Sequence[float],
    truth: GroundTruth,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(iy, ix, known) of every true free cell: its indices in the truth and whether its
    centre, taken into M_k, falls in a known map cell."""
    known = _known(occupancy_logodds)
    iy, ix = np.nonzero(truth.free)
    c = truth.cell_size
    pts_w = np.stack([(ix + 0.5) * c, (iy + 0.5) * c], axis=-1)
    pts_m = _pose(start_pose).inverse().apply(pts_w)
    jx = np.floor((pts_m[:, 0] - origin[0]) / cell_size).astype(np.int64)
    jy = np.floor((pts_m[:, 1] - origin[1]) / cell_size).astype(np.int64)
    mrows, mcols = known.shape
    inside = (jx >= 0) & (jx < mcols) & (jy >= 0) & (jy < mrows)
    hit = np.zeros(len(ix), dtype=bool)
    hit[inside] = known[jy[inside], jx[inside]]
    return iy, ix, hit


def map_accuracy(
    occupancy_logodds: np.ndarray,
    origin: Sequence[float],
    cell_size: float,
    start_pose: Pose2D | Sequence[float],
    truth: GroundTruth,
    tolerance_cells: int = 1,
) -> float:
    """Share of known map cells whose state matches ground truth up to rasterisation.

    A known cell (l > 0 occupied, l < 0 free) is taken to W by its centre; it matches when
    ground truth holds the same state in some truth cell within `tolerance_cells` (a square
    neighbourhood) of the cell it lands in. Cells landing outside the world rectangle are
    left out, except that those within `tolerance_cells` of it count against the nearest
    border cell (hits on the outer wall fall on either side of it). Returns NaN when no
    known cell lands in the world: there is nothing to be right or wrong about.
    """
    if tolerance_cells < 0:
        raise ValueError(f"tolerance_cells must be >= 0, got {tolerance_cells}")
    lo = np.asarray(occupancy_logodds, dtype=np.float64)
    known = _known(lo)
    pts = cells_to_world(lo.shape, origin, cell_size, start_pose, known)
    says_occupied = lo[known] > 0.0

    margin = tolerance_cells * truth.cell_size
    x, y = pts[:, 0], pts[:, 1]
    keep = (x >= -margin) & (x <= truth.width + margin) & (y >= -margin)
    keep &= y <= truth.height + margin
    if not keep.any():
        return float("nan")
    rows, cols = truth.shape
    ix = np.clip(np.floor(x[keep] / truth.cell_size), 0, cols - 1).astype(np.int64)
    iy = np.clip(np.floor(y[keep] / truth.cell_size), 0, rows - 1).astype(np.int64)

    if tolerance_cells == 0:
        occ_near, free_near = truth.occupied, truth.free
    else:
        from scipy import ndimage  # a third of a second to import: the recorder never needs it

        square = np.ones((3, 3), dtype=bool)
        occ_near = ndimage.binary_dilation(truth.occupied, square, iterations=tolerance_cells)
        free_near = ndimage.binary_dilation(truth.free, square, iterations=tolerance_cells)
    match = np.where(says_occupied[keep], occ_near[iy, ix], free_near[iy, ix])
    return float(match.mean())


def exploration_time(visits: np.ndarray) -> int | None:
    """SE: the first tick by which every sector has been visited at least once, or None.

    visits[t, s] is True when some robot is in sector s at tick t.
    """
    v = np.asarray(visits, dtype=bool)
    if v.ndim != 2:
        raise ValueError(f"visits must be (ticks, sectors), got shape {v.shape}")
    if v.shape[0] == 0:
        return None
    done = np.logical_or.accumulate(v, axis=0).all(axis=1)
    return int(np.argmax(done)) if done.any() else None


def surveillance_interval(visits: np.ndarray) -> int:
    """SI: the longest interval in ticks between two consecutive visits of any sector.

    The run's first tick (0) and last tick (T - 1) count as visits of every sector, so that
    the wait for a first visit and the time since the last one are gaps too; a sector
    never visited scores T - 1. A sector visited at every tick scores 1 (0 if T == 1).
    Returns 0 for a run with no ticks.
    """
    v = np.asarray(visits, dtype=bool)
    if v.ndim != 2:
        raise ValueError(f"visits must be (ticks, sectors), got shape {v.shape}")
    n_ticks, n_sectors = v.shape
    if n_ticks == 0 or n_sectors == 0:
        return 0
    marks = v.copy()
    marks[0, :] = True
    marks[-1, :] = True
    # for each tick and sector, the tick of the latest mark at or before it
    ticks = np.arange(n_ticks)[:, None]
    last = np.maximum.accumulate(np.where(marks, ticks, -1), axis=0)
    # a gap ends at each mark t > 0: t minus the previous mark (the latest before t)
    prev = np.vstack([np.full((1, n_sectors), -1), last[:-1]])
    gaps = np.where(marks & (prev >= 0), ticks - prev, 0)
    return int(gaps.max())
