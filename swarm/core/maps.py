"""A robot's map layers in its own frame: occupancy, pheromone and trace (docs/design.md, maps).

- `OccupancyGrid`: log-odds (float32), 0 = unknown, clamped to [-l_max, l_max]; updated
  from a laser scan with an inverse sensor model (free along each beam, occupied at the
  hit when the beam returned before max range).
- `PheromoneMap`: tau in [0, 1] (float64), NaN = never touched, read as tau(0). Deposit and
  evaporation follow the paper's equations 3-6; evaporation is applied lazily per cell from
  its last-write tick, since it is a pure power of (1 - rho).
- `TraceLayer`: uint8, 1 where this robot (or a robot whose map it merged) has been.

All updates are vectorised over a tile-aligned window around the robot.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from swarm.core import kernels
from swarm.core.geometry import Pose2D
from swarm.core.grid import TileGrid
from swarm.core.settings import Settings

DECAY_TABLE = 4097  # evaporation factors tabulated for lags 0 .. 4096 ticks


def beam_angles(settings: Settings) -> np.ndarray:
    """Body-frame angles [rad] of the laser beams, evenly over the field of view."""
    half = math.radians(settings.laser_fov) / 2.0
    return np.linspace(-half, half, settings.laser_beams)


def beam_step(angles: np.ndarray) -> tuple[float, float]:
    """(first beam's angle, step between beams) [rad] of evenly spaced beam angles."""
    return float(angles[0]), float((angles[-1] - angles[0]) / (len(angles) - 1))


class OccupancyGrid:
    """Log-odds occupancy in the robot's own frame."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.grid = TileGrid(settings.cell_size, settings.tile_cells, np.float32, 0.0,
                             epsilon=settings.share_epsilon_logodds)
        self._steps = np.arange(int(math.ceil(settings.laser_range / settings.cell_size))) + 0.5

    def update_from_scan(self, pose: Pose2D, ranges: np.ndarray, angles: np.ndarray) -> None:
        """Inverse sensor model over one scan taken at `pose` (map frame)."""
        s, g = self.settings, self.grid
        c = g.cell_size
        rmax = s.laser_range
        ranges = np.minimum(np.asarray(ranges, dtype=np.float64), rmax)  # decoded: finite, >= 0
        n = int(math.ceil(rmax / c)) + 1
        ix, iy = int(math.floor(pose.x / c)), int(math.floor(pose.y / c))
        rows, cols, wx0, wy0 = g.window(ix - n, iy - n, ix + n, iy + n)
        ang = pose.theta + np.asarray(angles, dtype=np.float64)
        # every cell along each beam, in cell units relative to the window (non-negative, so
        # the kernel's truncation is a floor)
        ox, oy = pose.x / c - wx0, pose.y / c - wy0
        hit = ranges < rmax - 1e-9
        blocks = kernels.scan_update(g.data[rows, cols], ox, oy, np.cos(ang), np.sin(ang),
                                     self._steps, ranges / c, hit, np.float32(s.l_free),
                                     np.float32(s.l_occ), np.float32(s.l_max), g.tile_cells)
        # saturated cells do not make a tile new
        g.note_blocks(rows, cols, blocks)

    def known(self) -> np.ndarray:
        """Where the grid holds evidence (log-odds not 0), as a boolean array."""
        return self.grid.data != 0


@functools.lru_cache(maxsize=8)
def _beam_bounds(a0: float, da: float, beams: int) -> np.ndarray:
    """tan of the angles half-way between neighbouring beams of a scan (the first at a0,
    da apart [rad]): -inf at or below -90 deg, +inf at or above 90 deg, where a bearing in
    the front half-plane is always above, or always below, them."""
    mid = a0 + (np.arange(beams - 1) + 0.5) * da
    tangents = np.where(mid <= -math.pi / 2, -np.inf,
                        np.where(mid >= math.pi / 2, np.inf, np.tan(mid)))
    tangents.setflags(write=False)
    return tangents


class PheromoneMap:
    """Virtual pheromone tau, lazily evaporated, in the robot's own frame."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.grid = TileGrid(settings.cell_size, settings.tile_cells, np.float64, np.nan,
                             epsilon=settings.share_epsilon)
        # tick at which each cell's stored value was exact (same layout as `grid`); int32
        # holds 2**31 ticks and halves the layer that is as large as the pheromone itself
        self.stamp = TileGrid(settings.cell_size, settings.tile_cells, np.int32, 0)
        self.keep = 1.0 - settings.rho
        self._disc_cache: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._table: np.ndarray | None = None

    def __getstate__(self) -> dict:
        # the disc and the table are derived from the settings: not worth a checkpoint's
        # bytes
        return {**self.__dict__, "_disc_cache": None, "_table": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update({"_table": None, **state})

    def window(self, ix0: int, iy0: int, ix1: int, iy1: int) -> tuple[slice, slice, int, int]:
        """A tile-aligned window (see TileGrid.window) with the stamps kept aligned."""
        out = self.grid.window(ix0, iy0, ix1, iy1)
        self.stamp.match_layout(self.grid)
        return out

    @property
    def table(self) -> np.ndarray:
        """(1 - rho) ** k for k = 0 .. DECAY_TABLE - 1 (evaporation over k ticks)."""
        if self._table is None:
            self._table = self.keep ** np.arange(DECAY_TABLE, dtype=np.float64)
        return self._table

    def decay(self, lag: np.ndarray) -> np.ndarray:
        """(1 - rho) ** lag for integer lags (a table lookup for lags under DECAY_TABLE).

        Negative lags only occur at never-touched (NaN) cells and are read as 0.
        """
        lag = np.maximum(lag, 0)
        table = self.table
        if not lag.size or int(lag.max()) < len(table):
            return table[lag]
        return np.where(lag < len(table), table[np.minimum(lag, len(table) - 1)],
                        self.keep ** lag.astype(np.float64))

    def materialize(self, rows: slice, cols: slice, t: int) -> np.ndarray:
        """Bring a window's stored values to tick t; returns the (view of the) values."""
        vals = self.grid.data[rows, cols]
        st = self.stamp.data[rows, cols]
        if kernels.materialize(vals, st, t, self.table):
            return vals
        lag = t - st  # a lag past the decay table
        if np.any(lag):
            vals *= self.decay(lag)
            st[...] = t
        return vals

    def value_at(self, ix: np.ndarray, iy: np.ndarray, t: int) -> np.ndarray:
        """tau at cells, at tick t (unknown cells read tau(0))."""
        ix = np.asarray(ix, dtype=np.int64)
        iy = np.asarray(iy, dtype=np.int64)
        self.stamp.match_layout(self.grid)
        ox, oy = self.grid.origin_cell
        flat = kernels.pheromone_at(self.grid.data, self.stamp.data, ox, oy, ix.ravel(),
                                    iy.ravel(), t, self.table, self.keep, self.settings.tau0)
        return flat.reshape(ix.shape)

    def sample(self, xy: np.ndarray, t: int) -> np.ndarray:
        """The evaporated pheromone at the points `xy` [m] at iteration t (NaN: never
        deposited)."""
        ix, iy = self.grid.cell_of(xy)
        return self.value_at(ix, iy, t)

    def _disc(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cells (di, dj) that can lie within R_D of a robot in cell (0, 0), with the
        offsets of their centres from that cell's corner [m]."""
        if self._disc_cache is None:
            c = self.grid.cell_size
            n = int(math.ceil(self.settings.sense_radius / c)) + 1
            dj, di = np.mgrid[-n:n + 1, -n:n + 1]
            gap = np.maximum(np.abs(di) - 1, 0) ** 2 + np.maximum(np.abs(dj) - 1, 0) ** 2
            keep = gap <= (self.settings.sense_radius / c) ** 2
            di, dj = di[keep].astype(np.int64), dj[keep].astype(np.int64)
            self._disc_cache = (di, dj, (di + 0.5) * c, (dj + 0.5) * c)
        return self._disc_cache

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
        # the cells of the disc around the robot, relative to the robot's cell
        di, dj, ox, oy = self._disc()
        ranges = np.minimum(np.asarray(ranges, dtype=np.float64), s.laser_range)
        angles = np.asarray(angles, dtype=np.float64)
        # laser hits: cells that hold a wall are marked as strong pheromone (walls repel)
        hit = ranges < s.laser_range - 1e-9
        ang = pose.theta + angles[hit]
        hx = np.floor((pose.x + ranges[hit] * np.cos(ang)) / c).astype(np.int64) - wx0
        hy = np.floor((pose.y + ranges[hit] * np.sin(ang)) / c).astype(np.int64) - wy0
        a0, da = beam_step(angles)
        blocks = kernels.deposit(
            self.grid.data[rows, cols], self.stamp.data[rows, cols], di, dj, ox, oy,
            ix * c - pose.x, iy * c - pose.y, math.cos(pose.theta), math.sin(pose.theta), rd,
            ix - wx0, iy - wy0, ranges, _beam_bounds(a0, da, len(angles)), a0, da, t,
            self.table, s.tau0, self.keep, s.delta, s.sigma * s.sigma, hx, hy,
            s.obstacle_tau, self.grid.tile_cells)
        self.grid.note_blocks(rows, cols, blocks)

    def evaporate_eager(self, t: int) -> None:
        """Apply evaporation to every stored cell up to tick t, one step at a time.

        Reference form of equation 5 (used by tests; the runtime evaporates lazily).
        """
        vals, st = self.grid.data, self.stamp.data
        while True:
            behind = st < t
            if not behind.any():
                return
            vals[behind] *= self.keep
            st[behind] += 1

    def dense_at(self, t: int) -> tuple[np.ndarray, tuple[float, float]]:
        """tau at tick t over the allocated box (float32, NaN unknown) and its corner [m]."""
        arr, corner = self.grid.dense()
        if arr.size:
            self.stamp.match_layout(self.grid)
            box = self.grid.bounds()
            assert box is not None  # arr has cells, so some tile is allocated
            tx0, ty0, _, _ = box
            tc = self.grid.tile_cells
            r0, c0 = (ty0 - self.grid.ty0) * tc, (tx0 - self.grid.tx0) * tc
            st = self.stamp.data[r0:r0 + arr.shape[0], c0:c0 + arr.shape[1]]
            arr = arr * self.decay(t - st)
        return arr.astype(np.float32), corner


class TraceLayer:
    """Cells physically occupied by this robot or by robots whose maps were merged."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.grid = TileGrid(settings.cell_size, settings.tile_cells, np.uint8, 0)

    def mark(self, pose: Pose2D) -> None:
        """Mark the cells under the robot's disc."""
        g = self.grid
        c = g.cell_size
        r = self.settings.robot_radius
        n = int(math.ceil(r / c)) + 1
        ix, iy = int(math.floor(pose.x / c)), int(math.floor(pose.y / c))
        rows, cols, wx0, wy0 = g.window(ix - n, iy - n, ix + n, iy + n)
        h, w = rows.stop - rows.start, cols.stop - cols.start
        cx = (wx0 + np.arange(w) + 0.5) * c - pose.x
        cy = (wy0 + np.arange(h) + 0.5) * c - pose.y
        inside = cx[None, :] ** 2 + cy[:, None] ** 2 <= r * r
        inside[iy - wy0, ix - wx0] = True  # the centre cell always counts
        view = g.data[rows, cols]
        changed = inside & (view == 0)
        view[inside] = 1
        g.touch(rows, cols, changed)


LAYERS = ("occupancy", "pheromone", "trace")


class RobotMap:
    """The three layers of one robot, and the tick its layers are current at."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.occupancy = OccupancyGrid(settings)
        self.pheromone = PheromoneMap(settings)
        self.trace = TraceLayer(settings)
        self.time = -1  # tick the pheromone values are exact at (-1: before the first)

    def layer(self, name: str) -> TileGrid:
        """The grid of a layer by name: `occupancy`, `pheromone` or `trace`."""
        return {"occupancy": self.occupancy.grid, "pheromone": self.pheromone.grid,
                "trace": self.trace.grid}[name]

    def snapshot(self) -> dict[str, tuple[np.ndarray, tuple[float, float]]]:
        """Dense copies of each layer at the map's time: occupancy log-odds (float32),
        pheromone tau (float32, NaN unknown), trace (uint8), each with its corner [m]."""
        return {
            "occupancy": self.occupancy.grid.dense(),
            "pheromone": self.pheromone.dense_at(self.time),
            "trace": self.trace.grid.dense(),
        }

    def digest(self) -> str:
        """sha256 over the layers' dense arrays and corners (equal maps, equal digests)."""
        return layers_digest(self.snapshot())


def layers_digest(layers: dict[str, tuple[np.ndarray, tuple[float, float]]]) -> str:
    """sha256 of map layers given as {name: (array, corner)}; NaN-safe, layout-exact."""
    import hashlib  # here, not at the top: hashlib maps OpenSSL's libcrypto into every
    # agent, and only the tools that read a log compute digests

    h = hashlib.sha256()
    for name in LAYERS:
        arr, corner = layers[name]
        a = np.ascontiguousarray(arr)
        h.update(name.encode())
        h.update(np.asarray(a.shape, dtype=np.int64).tobytes())
        h.update(np.asarray(corner, dtype=np.float64).round(9).tobytes())
        h.update(a.tobytes())
    return h.hexdigest()
