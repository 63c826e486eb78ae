"""A world file from an occupancy grid (a map_server map): walls, sectors and a start.

The world's frame W has its origin at the grid's lower-left corner, so the world is
cols x rows cells of `resolution` m. A cell is free when its occupancy is known and below
50 %; every other cell, occupied or unknown, is solid, so that robots stay inside the
mapped free space. The solid cells' outlines become the walls (`swarm/core/wall_trace.py`),
the sectors an equal grid over the world, and the start region must be all free cells.
"""

from __future__ import annotations

import math
import re

import numpy as np
from scipy import ndimage

from swarm.core.wall_trace import trace_walls
from swarm.core.world import World, parse_world

__all__ = ["ImportError_", "default_start", "free_cells", "world_from_grid"]

SECTOR_SIZE = 5.0  # [m] the default sectors' size, as in the built-in worlds
START_SIDE = 5.0  # [m] the default start region's largest side
MIN_START_SIDE = 1.0  # [m] smaller free squares hold no robot with room to turn


class ImportError_(ValueError):  # noqa: N801 - the builtin ImportError means something else
    """An import option that cannot work with this map; names the option and the reason."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


def free_cells(grid: np.ndarray) -> np.ndarray:
    """bool [row, col]: the cells a robot may drive in (known and below 50 % occupied)."""
    g = np.asarray(grid)
    return (g >= 0) & (g < 50)


def default_start(free: np.ndarray, resolution: float) -> tuple[float, float, float, float]:
    """The largest all-free square (at most START_SIDE m), the lowest row, then column,
    first among equals: x0, y0, x1, y1 [m]."""
    reach = ndimage.distance_transform_cdt(np.pad(free, 1), metric="chessboard")[1:-1, 1:-1]
    if not free.any():
        raise ImportError_("start", "the map has no free cell")
    r, c = np.unravel_index(int(np.argmax(reach)), reach.shape)
    half = min(int(reach[r, c]) - 1, int((START_SIDE / resolution - 1) / 2 + 1e-9))
    side = (2 * half + 1) * resolution
    if side < MIN_START_SIDE - 1e-9:
        raise ImportError_("start", f"the map's largest free square is {side:g} m wide; a "
                           f"start region needs {MIN_START_SIDE:g} m")
    return ((c - half) * resolution, (r - half) * resolution,
            (c + half + 1) * resolution, (r + half + 1) * resolution)


def check_start(free: np.ndarray, resolution: float,
                start: tuple[float, float, float, float]) -> None:
    """Refuse a start region outside the world or holding a cell that is not free."""
    rows, cols = free.shape
    width, height = cols * resolution, rows * resolution
    x0, y0, x1, y1 = start
    if not (x0 < x1 and y0 < y1):
        raise ImportError_("start", f"needs x0 < x1 and y0 < y1, got {list(start)}")
    if x0 < 0 or y0 < 0 or x1 > width + 1e-9 or y1 > height + 1e-9:
        raise ImportError_("start", f"region {list(start)} is not inside the {width:g} x "
                           f"{height:g} m map")
    c0, r0 = math.floor(x0 / resolution + 1e-9), math.floor(y0 / resolution + 1e-9)
    c1, r1 = math.ceil(x1 / resolution - 1e-9), math.ceil(y1 / resolution - 1e-9)
    bad = ~free[r0:r1, c0:c1]
    if bad.any():
        br, bc = np.argwhere(bad)[0]
        x, y = (c0 + bc + 0.5) * resolution, (r0 + br + 0.5) * resolution
        raise ImportError_("start", f"region {list(start)} is not free: {int(bad.sum())} of its "
                           f"{bad.size} cells are walls or unknown, the first at "
                           f"({x:g}, {y:g}) m")


def _num(v: float) -> str:
    return repr(round(float(v), 6) + 0.0)


def world_from_grid(grid: np.ndarray, resolution: float, name: str, *,
                    sectors: tuple[int, int] | None = None,
                    start: tuple[float, float, float, float] | None = None,
                    tolerance: float | None = None, note: str = "") -> tuple[str, World]:
    """(TOML text, world) of an occupancy grid ([row, col], row 0 at the bottom; -1
    unknown, 0..100). `tolerance` [m] bounds how far a simplified wall strays from the
    cells' outline (default half a cell); `note` is written as a comment at the top."""
    g = np.asarray(grid)
    if g.ndim != 2 or g.size == 0:
        raise ImportError_("image", f"expected a 2-D grid with cells, got shape {g.shape}")
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ImportError_("resolution", f"must be a positive number, got {resolution}")
    tol = 0.5 * resolution if tolerance is None else float(tolerance)
    if not (tol >= 0 and math.isfinite(tol)):
        raise ImportError_("tolerance", f"must be a number >= 0 m, got {tolerance}")
    rows, cols = g.shape
    width, height = cols * resolution, rows * resolution
    if sectors is None:
        sectors = (max(1, round(width / SECTOR_SIZE)), max(1, round(height / SECTOR_SIZE)))
    if len(sectors) != 2 or min(sectors) < 1:
        raise ImportError_("sectors", f"columns and rows must be >= 1, got {sectors}")
    free = free_cells(g)
    if start is None:
        start = default_start(free, resolution)
    else:
        check_start(free, resolution, start)
    walls = trace_walls(~free, resolution, tol)
    clean = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "imported"
    lines = [f"# {line}" for line in note.splitlines()]
    lines += [f'name = "{clean}"', f"width = {_num(width)}", f"height = {_num(height)}",
              f"sectors = [{int(sectors[0])}, {int(sectors[1])}]",
              f"start = [{', '.join(_num(v) for v in start)}]", "walls = ["]
    lines += [f"  [{', '.join(_num(v) for v in w)}]," for w in walls]
    lines.append("]")
    text = "\n".join(lines) + "\n"
    return text, parse_world(text, f"{clean}.toml")
