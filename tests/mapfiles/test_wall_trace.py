"""Tracing walls from a raster, and worlds from occupancy grids (swarm/core/wall_trace.py,
swarm/core/map_import.py), with the round trip of rooms1's truth."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.map_import import ImportError_, world_from_grid
from swarm.core.wall_trace import outlines, simplify_loop, trace_walls
from swarm.core.world import load_world, parse_world, rasterise

pytestmark = pytest.mark.unit


def _segments(walls: np.ndarray) -> set[tuple[float, ...]]:
    return {tuple(round(float(v), 9) for v in w) for w in walls}


def test_one_cell_is_a_square_counter_clockwise():
    solid = np.zeros((3, 3), dtype=bool)
    solid[1, 1] = True
    assert outlines(solid) == [[(1, 1), (2, 1), (2, 2), (1, 2)]]
    assert _segments(trace_walls(solid, 0.5, 0.0)) == {
        (0.5, 0.5, 1.0, 0.5), (1.0, 0.5, 1.0, 1.0), (1.0, 1.0, 0.5, 1.0), (0.5, 1.0, 0.5, 0.5)}


def test_a_block_is_four_segments_and_a_hole_has_its_own_outline():
    solid = np.zeros((6, 7), dtype=bool)
    solid[1:5, 1:6] = True
    assert len(trace_walls(solid, 1.0, 0.0)) == 4
    solid[2:4, 2:5] = False  # a hole: its outline runs clockwise
    loops = outlines(solid)
    assert sorted(len(lp) for lp in loops) == [4, 4]
    assert len(trace_walls(solid, 1.0, 0.0)) == 8


def test_corner_touching_cells_keep_outlines_of_their_own():
    solid = np.array([[1, 0], [0, 1]], dtype=bool)
    loops = outlines(solid)
    assert sorted(sorted(lp) for lp in loops) == [[(0, 0), (0, 1), (1, 0), (1, 1)],
                                                  [(1, 1), (1, 2), (2, 1), (2, 2)]]


def test_border_segments_are_left_out():
    solid = np.zeros((4, 4), dtype=bool)
    solid[0, :] = True  # the bottom row: its lower edge is the world's boundary
    walls = trace_walls(solid, 1.0, 0.0)
    assert _segments(walls) == {(4.0, 1.0, 0.0, 1.0)}  # the sides lie on the border too


def test_a_staircase_simplifies_within_the_tolerance():
    solid = np.zeros((12, 12), dtype=bool)
    for i in range(10):
        solid[i + 1, i + 1] = True
        solid[i + 1, i + 2] = True  # a slanted wall, two cells thick
    exact = trace_walls(solid, 0.1, 0.0)
    loose = trace_walls(solid, 0.1, 0.1)
    assert len(exact) > 30 and len(loose) <= 6
    # every corner of the exact outline stays within the tolerance of the simplified one
    pts = exact[:, :2]
    d = _distance(pts, loose)
    assert d.max() <= 0.1 + 1e-9


def test_simplify_keeps_short_loops():
    sq = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    assert simplify_loop(sq, 5.0) == sq


def _distance(points: np.ndarray, segs: np.ndarray, linf: bool = False) -> np.ndarray:
    """Distance of each point to the nearest segment (Euclidean, or the L-inf norm of the
    offset to the nearest point found by projection)."""
    a, b = segs[None, :, :2], segs[None, :, 2:]
    p = points[:, None, :]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab ** 2).sum(-1), 1e-12), 0, 1)
    off = a + t[..., None] * ab - p
    d = np.abs(off).max(-1) if linf else np.hypot(off[..., 0], off[..., 1])
    return d.min(axis=1)


def _samples(segs: np.ndarray, step: float) -> np.ndarray:
    out = []
    for x0, y0, x1, y1 in segs:
        n = max(2, int(np.ceil(np.hypot(x1 - x0, y1 - y0) / step)) + 1)
        t = np.linspace(0, 1, n)
        out.append(np.stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)], axis=1))
    return np.concatenate(out)


def test_rooms1_round_trip_walls_within_one_cell():
    """Export rooms1's truth (walls occupied), import it: every point of the new walls lies
    within one cell (L-inf: inside the 3 x 3 cells around) of an old wall, and every point
    of an old wall within one cell of a new wall or of the boundary."""
    old = load_world("rooms1")
    cell = 0.1
    truth = rasterise(old, cell)
    grid = np.where(truth.occupied, 100, 0).astype(np.int8)
    text, new = world_from_grid(grid, cell, "rooms1", start=old.start)
    assert parse_world(text) == new
    assert (new.width, new.height, new.sectors, new.start) == (30.0, 20.0, (6, 4), old.start)
    new_pts = _samples(new.walls, cell / 4)
    assert _distance(new_pts, old.all_walls, linf=True).max() <= cell + 1e-9
    old_pts = _samples(old.walls, cell / 4)
    assert _distance(old_pts, new.all_walls, linf=True).max() <= cell + 1e-9
    # and the doorways stay open: the new walls occupy no cell farther than one cell from
    # an old wall's cell
    again = rasterise(new, cell)
    assert not (again.occupied & ~_dilate(truth.occupied, 1)).any()


def _dilate(a: np.ndarray, n: int) -> np.ndarray:
    from scipy import ndimage

    return ndimage.binary_dilation(a, np.ones((3, 3), bool), iterations=n)


def test_default_start_is_a_free_square_and_sectors_about_5m():
    grid = np.zeros((100, 160), dtype=np.int8)  # 16 x 10 m at 0.1 m, a wall on the left
    grid[:, :30] = 100
    text, world = world_from_grid(grid, 0.1, "box")
    x0, y0, x1, y1 = world.start
    assert x0 >= 3.0 and x1 - x0 == pytest.approx(4.9) and y1 - y0 == pytest.approx(4.9)
    assert world.sectors == (3, 2)
    assert len(world.walls) == 1  # the left block's inner edge (the rest is the border)


def test_start_must_be_free():
    grid = np.zeros((50, 50), dtype=np.int8)
    grid[20:30, 25] = 100
    with pytest.raises(ImportError_) as exc:
        world_from_grid(grid, 0.1, "w", start=(2.0, 2.0, 3.0, 3.0))
    assert exc.value.field == "start" and "(2.55, 2.05)" in exc.value.reason
    unknown = np.full((50, 50), -1, dtype=np.int8)
    with pytest.raises(ImportError_, match="no free cell"):
        world_from_grid(unknown, 0.1, "w")
    with pytest.raises(ImportError_, match="not inside"):
        world_from_grid(grid, 0.1, "w", start=(4.0, 4.0, 6.0, 6.0))
    narrow = np.full((50, 50), 100, dtype=np.int8)
    narrow[10:15, 10:40] = 0  # a corridor 0.5 m wide holds no start
    with pytest.raises(ImportError_, match="largest free square is 0.5 m"):
        world_from_grid(narrow, 0.1, "w")
