"""Worlds: the TOML world file, its ground-truth raster and exact 2D ray casting.

A world is a `width` x `height` rectangle in the world frame W (metres, origin at the
lower-left corner, x right, y up) with interior wall segments, a start region and a grid
of equal sectors (docs/design.md, maps). Only the world server and the evaluator see it.

File format (every field is checked; a bad file raises `WorldError` naming the file, the
field and the reason)::

    name = "rooms1"
    width = 30.0                      # [m]
    height = 20.0                     # [m]
    sectors = [6, 4]                  # columns, rows of equal sectors
    start = [0.5, 14.5, 9.5, 19.5]    # start region x0, y0, x1, y1 [m]
    walls = [[10.0, 0.0, 10.0, 8.0]]  # segments x0, y0, x1, y1 [m]; optional, default []

The outer boundary is implied and never listed in `walls`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swarm.core import kernels
from swarm.core.geometry import Pose2D

__all__ = [
    "GroundTruth",
    "World",
    "WorldError",
    "builtin_worlds",
    "load_world",
    "parse_world",
    "rasterise",
    "ray_cast",
    "world_text",
]

_REQUIRED = ("name", "width", "height", "sectors", "start")
_OPTIONAL = ("walls", "starts")
_SNAP = 1e-9  # [cells] slack when counting the cells that cover a length
_U_EPS = 1e-9  # [-] slack on a segment's parameter so rays through joints never leak
_COLINEAR = 1e-12  # [m] a segment this close to a ray's line lies on it


class WorldError(ValueError):
    """A world file is unusable; the message names the file, the field and the reason."""

    def __init__(self, path: str, field: str, reason: str) -> None:
        self.path = path
        self.field = field
        self.reason = reason
        super().__init__(f"{path}: field '{field}': {reason}")


# --- the world ------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class World:
    """A rectangular world with interior walls, a start region and a sector grid."""

    name: str
    width: float  # [m]
    height: float  # [m]
    sectors: tuple[int, int]  # columns, rows
    start: tuple[float, float, float, float]  # x0, y0, x1, y1 [m]
    walls: np.ndarray  # (n, 4) interior segments x0, y0, x1, y1 [m]
    source: str = ""  # the TOML text, logged as an attachment
    # optional fixed start poses (x, y, theta [rad]) for robots 0, 1, ...; the others
    # start at seeded random poses in the start region
    starts: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        walls = np.array(self.walls, dtype=np.float64).reshape(-1, 4)
        walls.setflags(write=False)
        object.__setattr__(self, "walls", walls)
        object.__setattr__(self, "sectors", (int(self.sectors[0]), int(self.sectors[1])))
        object.__setattr__(self, "start", tuple(float(v) for v in self.start))
        object.__setattr__(self, "width", float(self.width))
        object.__setattr__(self, "height", float(self.height))

    def _key(self) -> tuple[Any, ...]:
        return (self.name, self.width, self.height, self.sectors, self.start, self.walls.tobytes(),
                self.starts)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, World):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return (
            f"World(name={self.name!r}, width={self.width}, height={self.height}, "
            f"sectors={self.sectors}, start={self.start}, walls=<{len(self.walls)} segments>)"
        )

    @cached_property
    def boundary(self) -> np.ndarray:
        """The four outer segments, (4, 4), counter-clockwise from the lower-left corner."""
        w, h = self.width, self.height
        b = np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], dtype=np.float64)
        b.setflags(write=False)
        return b

    @cached_property
    def all_walls(self) -> np.ndarray:
        """Boundary then interior walls, (4 + n, 4): what physics and the laser see."""
        a = np.concatenate([self.boundary, self.walls], axis=0)
        a.setflags(write=False)
        return a

    @property
    def n_sectors(self) -> int:
        """How many sectors the world is cut into (the explored fraction's denominator)."""
        return self.sectors[0] * self.sectors[1]

    @property
    def sector_size(self) -> tuple[float, float]:
        """Width and height of one sector [m]."""
        return self.width / self.sectors[0], self.height / self.sectors[1]

    def sector_of(self, xy: np.ndarray) -> np.ndarray:
        """Sector index of each point (..., 2) in W: row * cols + col, -1 outside.

        Rows count up from the bottom. The rectangle is closed: points on its right or top
        edge belong to the last column or row.
        """
        pts = np.asarray(xy, dtype=np.float64)
        cols, rows = self.sectors
        x, y = pts[..., 0], pts[..., 1]
        inside = (x >= 0.0) & (x <= self.width) & (y >= 0.0) & (y <= self.height)
        with np.errstate(invalid="ignore"):
            col = np.clip(np.floor(x * (cols / self.width)), 0, cols - 1)
            row = np.clip(np.floor(y * (rows / self.height)), 0, rows - 1)
        col = np.where(inside, col, 0).astype(np.int64)
        row = np.where(inside, row, 0).astype(np.int64)
        return np.where(inside, row * cols + col, -1)

    def sector_bounds(self, i: int) -> tuple[float, float, float, float]:
        """Rectangle x0, y0, x1, y1 [m] of sector i."""
        if not 0 <= i < self.n_sectors:
            raise IndexError(f"sector {i} out of range 0..{self.n_sectors - 1}")
        cols, _ = self.sectors
        sw, sh = self.sector_size
        col, row = i % cols, i // cols
        return col * sw, row * sh, (col + 1) * sw, (row + 1) * sh


# --- loading and validation -----------------------------------------------------------


def builtin_worlds() -> list[str]:
    """Names of the worlds shipped in `swarm/worlds/`."""
    folder = resources.files("swarm").joinpath("worlds")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_world(name_or_path: str) -> World:
    """A built-in world by name (`rooms1`) or a world file by path."""
    arg = str(name_or_path)
    names = builtin_worlds()
    if arg in names:
        text = resources.files("swarm").joinpath("worlds", f"{arg}.toml").read_text("utf-8")
        return parse_world(text, f"{arg}.toml")
    path = Path(arg)
    if path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise WorldError(arg, "(file)", f"cannot read the file: {exc}") from exc
        return parse_world(text, arg)
    looks_like_path = arg.endswith(".toml") or "/" in arg or "\\" in arg
    reason = (
        "no such file"
        if looks_like_path
        else f"no built-in world of that name (built-in: {', '.join(names)}) and no such file"
    )
    raise WorldError(arg, "(world)", reason)


def _type_name(v: object) -> str:
    return type(v).__name__


def _number(path: str, field: str, v: object) -> float:
    """A finite int or float (bool is not a number)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise WorldError(path, field, f"expected a number, got {_type_name(v)} {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise WorldError(path, field, f"expected a finite number, got {v!r}")
    return f


def _numbers(path: str, field: str, v: object, n: int, what: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        got = f"{len(v)} items" if isinstance(v, list) else f"{_type_name(v)} {v!r}"
        raise WorldError(path, field, f"expected {n} numbers {what}, got {got}")
    return [_number(path, f"{field}[{i}]", x) for i, x in enumerate(v)]


def parse_world(text: str, path: str = "<string>") -> World:
    """Parse and check a world file's text; `path` only names it in error messages."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(path, "(syntax)", f"not valid TOML: {exc}") from exc

    for key in doc:
        if key not in _REQUIRED + _OPTIONAL:
            allowed = ", ".join(_REQUIRED + _OPTIONAL)
            raise WorldError(path, key, f"unknown field (allowed: {allowed})")
    for key in _REQUIRED:
        if key not in doc:
            raise WorldError(path, key, "missing field")

    name = doc["name"]
    if not isinstance(name, str):
        raise WorldError(path, "name", f"expected a string, got {_type_name(name)} {name!r}")
    if not name.strip():
        raise WorldError(path, "name", "must not be empty")

    width = _number(path, "width", doc["width"])
    height = _number(path, "height", doc["height"])
    for key, v in (("width", width), ("height", height)):
        if v <= 0.0:
            raise WorldError(path, key, f"must be > 0 m, got {v}")

    sectors = doc["sectors"]
    if (
        not isinstance(sectors, list)
        or len(sectors) != 2
        or any(isinstance(s, bool) or not isinstance(s, int) for s in sectors)
    ):
        raise WorldError(path, "sectors", f"expected two integers [columns, rows], got {sectors!r}")
    if sectors[0] <= 0 or sectors[1] <= 0:
        raise WorldError(path, "sectors", f"columns and rows must be > 0, got {sectors!r}")

    size = f"the {width} x {height} m world"
    x0, y0, x1, y1 = _numbers(path, "start", doc["start"], 4, "[x0, y0, x1, y1]")
    if x0 >= x1 or y0 >= y1:
        raise WorldError(path, "start", f"needs x0 < x1 and y0 < y1, got {doc['start']!r}")
    if x0 < 0.0 or y0 < 0.0 or x1 > width or y1 > height:
        raise WorldError(path, "start", f"region {doc['start']!r} is not inside {size}")

    raw_walls = doc.get("walls", [])
    if not isinstance(raw_walls, list):
        raise WorldError(path, "walls", f"expected a list of segments, got {_type_name(raw_walls)}")
    walls = []
    for i, seg in enumerate(raw_walls):
        field = f"walls[{i}]"
        a, b, c, d = _numbers(path, field, seg, 4, "[x0, y0, x1, y1]")
        if a == c and b == d:
            raise WorldError(path, field, f"zero-length segment at ({a}, {b})")
        for px, py in ((a, b), (c, d)):
            if not (0.0 <= px <= width and 0.0 <= py <= height):
                raise WorldError(path, field, f"segment end ({px}, {py}) lies outside {size}")
        walls.append((a, b, c, d))

    raw_starts = doc.get("starts", [])
    if not isinstance(raw_starts, list):
        raise WorldError(path, "starts", f"expected a list of [x, y, theta], got "
                         f"{_type_name(raw_starts)}")
    starts = []
    for i, pose in enumerate(raw_starts):
        field = f"starts[{i}]"
        px, py, th = _numbers(path, field, pose, 3, "[x, y, theta]")
        if not (0.0 < px < width and 0.0 < py < height):
            raise WorldError(path, field, f"start ({px}, {py}) lies outside {size}")
        starts.append((px, py, th))

    return World(
        name=name,
        width=width,
        height=height,
        sectors=(sectors[0], sectors[1]),
        start=(x0, y0, x1, y1),
        walls=np.array(walls, dtype=np.float64).reshape(-1, 4),
        source=text,
        starts=tuple(starts),
    )


# --- ground truth raster --------------------------------------------------------------


def _grid_count(length: float, cell: float) -> int:
    """Cells of size `cell` needed to cover `length` (robust to 20 / 0.1 = 200.000...03)."""
    return max(1, math.ceil(length / cell - _SNAP))


def _segment_cells(
    seg: np.ndarray, cx: float, cy: float, ncols: int, nrows: int
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ix, iy) of every cell [ix*cx, (ix+1)*cx) x [iy*cy, (iy+1)*cy) the segment meets.

    The segment is cut where it crosses grid lines; each piece lies in one cell, so the
    crossing points and the piece midpoints name every cell it meets. Points are binned
    with the same floor(x / cell) as `GroundTruth.cell_index`, so a wall and a point on it
    agree on their cell. Cells are clamped to the grid: a segment on the far edge of the
    rectangle marks the last row or column.
    """
    x0, y0, x1, y1 = (float(v) for v in seg)
    ts = [np.array([0.0, 1.0])]
    for a, b, c in ((x0, x1, cx), (y0, y1, cy)):
        if a != b:
            lo, hi = sorted((a / c, b / c))
            ks = np.arange(math.floor(lo) + 1, math.ceil(hi), dtype=np.float64)
            ts.append((ks * c - a) / (b - a))
    t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
    t = np.concatenate([t, 0.5 * (t[:-1] + t[1:])])
    # (1 - t) a + t b is exact at both ends, so the end cells are those of the end points
    ix = np.floor(((1.0 - t) * x0 + t * x1) / cx).astype(np.int64)
    iy = np.floor(((1.0 - t) * y0 + t * y1) / cy).astype(np.int64)
    return np.clip(ix, 0, ncols - 1), np.clip(iy, 0, nrows - 1)


def _wall_raster(walls: np.ndarray, cx: float, cy: float, ncols: int, nrows: int) -> np.ndarray:
    occ = np.zeros((nrows, ncols), dtype=bool)
    for seg in walls:  # a loop per wall; each wall is vectorised
        ix, iy = _segment_cells(seg, cx, cy, ncols, nrows)
        occ[iy, ix] = True
    return occ


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The world rasterised on square cells: cell (ix, iy) = array[iy, ix] covers
    [ix*c, (ix+1)*c) x [iy*c, (iy+1)*c) in W; a cell is occupied when a wall meets it."""

    cell_size: float  # [m]
    occupied: np.ndarray  # (rows, cols) bool
    free: np.ndarray  # (rows, cols) bool, ~occupied
    sector: np.ndarray  # (rows, cols) int, sector of each cell centre
    width: float  # [m] the world's width (the raster may reach up to a cell beyond)
    height: float  # [m]

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the truth grids."""
        return self.occupied.shape

    def cell_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ix, iy, inside) of points (..., 2) in W; indices are 0 where not inside.

        Inside means within the closed world rectangle; points on its right or top edge
        fall into the last column or row.
        """
        pts = np.asarray(xy, dtype=np.float64)
        rows, cols = self.shape
        x, y = pts[..., 0], pts[..., 1]
        inside = (x >= 0.0) & (x <= self.width) & (y >= 0.0) & (y <= self.height)
        with np.errstate(invalid="ignore"):
            ix = np.clip(np.floor(np.where(inside, x, 0.0) / self.cell_size), 0, cols - 1)
            iy = np.clip(np.floor(np.where(inside, y, 0.0) / self.cell_size), 0, rows - 1)
        return ix.astype(np.int64), iy.astype(np.int64), inside

    def lookup(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(occupied, inside) for points (..., 2) in W; occupied is False outside."""
        ix, iy, inside = self.cell_index(xy)
        return self.occupied[iy, ix] & inside, inside


def rasterise(world: World, cell_size: float) -> GroundTruth:
    """Ground truth of a world on `cell_size` cells (boundary walls included)."""
    if not (cell_size > 0.0 and math.isfinite(cell_size)):
        raise ValueError(f"cell_size must be a positive number, got {cell_size}")
    cols = _grid_count(world.width, cell_size)
    rows = _grid_count(world.height, cell_size)
    occupied = _wall_raster(world.all_walls, cell_size, cell_size, cols, rows)
    centres_x = np.minimum((np.arange(cols) + 0.5) * cell_size, world.width)
    centres_y = np.minimum((np.arange(rows) + 0.5) * cell_size, world.height)
    gx, gy = np.meshgrid(centres_x, centres_y)
    sector = world.sector_of(np.stack([gx, gy], axis=-1))
    for a in (occupied, sector):
        a.setflags(write=False)
    free = ~occupied
    free.setflags(write=False)
    return GroundTruth(float(cell_size), occupied, free, sector, world.width, world.height)


# --- ray casting ----------------------------------------------------------------------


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
    that ray (a robot's own body). A ray starting on a segment reads 0. Exact; a compiled
    loop over rays x segments (`swarm.core.kernels.ray_cast`).
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    ang = np.asarray(angles, dtype=np.float64).reshape(-1)
    if len(o) != len(ang):
        raise ValueError(f"{len(o)} origins but {len(ang)} angles")
    seg = np.ascontiguousarray(walls, dtype=np.float64).reshape(-1, 4)
    disc = np.zeros((0, 3)) if circles is None else \
        np.ascontiguousarray(circles, dtype=np.float64).reshape(-1, 3)
    return kernels.ray_cast(seg, np.ascontiguousarray(o[:, 0]), np.ascontiguousarray(o[:, 1]),
                            np.cos(ang), np.sin(ang), float(max_range), disc, _U_EPS,
                            _COLINEAR)


# --- text picture ---------------------------------------------------------------------


def world_text(world: World, columns: int = 60) -> str:
    """An ASCII picture: '#' walls, '.' free, 'S' start region; top row is the top (y up)."""
    rows = max(4, min(60, round(columns * world.height / world.width / 2.0)))
    cx, cy = world.width / columns, world.height / rows
    # pull each wall's ends in a little so that a doorway narrower than two characters
    # still shows as a gap instead of vanishing under the characters its jambs touch
    walls = world.all_walls.copy()
    vec = walls[:, 2:] - walls[:, :2]
    length = np.hypot(vec[:, 0], vec[:, 1])[:, None]
    pull = np.minimum(0.3 * min(cx, cy), 0.25 * length) * vec / length
    walls[:, :2] += pull
    walls[:, 2:] -= pull
    occ = _wall_raster(walls, cx, cy, columns, rows)
    mx = (np.arange(columns) + 0.5) * cx
    my = (np.arange(rows) + 0.5) * cy
    x0, y0, x1, y1 = world.start
    start = ((my >= y0) & (my <= y1))[:, None] & ((mx >= x0) & (mx <= x1))[None, :]
    pic = np.full((rows, columns), ".", dtype="<U1")
    pic[start] = "S"
    pic[occ] = "#"
    cols, srows = world.sectors
    header = (
        f"{world.name}: {world.width:g} x {world.height:g} m, sectors {cols} x {srows} "
        f"({world.n_sectors}), {len(world.walls)} walls"
    )
    return "\n".join([header, *("".join(r) for r in pic[::-1])]) + "\n"


class StartPoseError(ValueError):
    """The start region cannot hold the requested robots."""


def start_poses(world: World, n: int, radius: float, rng: np.random.Generator) -> list[Pose2D]:
    """n seeded start poses inside the start region, apart from each other and the walls."""
    x0, y0, x1, y1 = world.start
    walls = world.all_walls
    poses: list[Pose2D] = [Pose2D(*p) for p in world.starts[:n]]
    for _ in range(n - len(poses)):
        for _attempt in range(10_000):
            x = rng.uniform(x0 + radius, x1 - radius)
            y = rng.uniform(y0 + radius, y1 - radius)
            th = rng.uniform(-math.pi, math.pi)
            if any(math.hypot(x - p.x, y - p.y) < 2 * radius + 0.1 for p in poses):
                continue
            if _wall_clearance(walls, x, y) < radius + 0.05:
                continue
            poses.append(Pose2D(x, y, th))
            break
        else:
            raise StartPoseError(f"the start region {list(world.start)} of world '{world.name}' "
                                 f"cannot hold {n} robots of radius {radius} m (robot {len(poses)} "
                                 "found no free place): use fewer robots, or a world whose start "
                                 "region is larger")
    return poses


def _wall_clearance(walls: np.ndarray, x: float, y: float) -> float:
    a, b = walls[:, :2], walls[:, 2:]
    ab = b - a
    t = np.clip(((x - a[:, 0]) * ab[:, 0] + (y - a[:, 1]) * ab[:, 1]) /
                np.maximum((ab ** 2).sum(axis=1), 1e-12), 0.0, 1.0)
    px = a[:, 0] + t * ab[:, 0] - x
    py = a[:, 1] + t * ab[:, 1] - y
    return float(np.sqrt(px * px + py * py).min())
