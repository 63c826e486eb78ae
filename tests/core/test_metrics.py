"""Run metrics against hand-made worlds, maps and visit matrices (swarm/metrics.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.core.geometry import IDENTITY, Pose2D
from swarm.core.metrics import (
    cells_to_world,
    exploration_time,
    explored_fraction,
    explored_sectors,
    map_accuracy,
    mapped_area_fraction,
    surveillance_interval,
    team_explored_fraction,
)
from swarm.core.world import World, load_world, rasterise

pytestmark = pytest.mark.unit

POSES = [
    Pose2D(0.0, 0.0, 0.0),
    Pose2D(3.3, 17.1, -0.4),
    Pose2D(12.34, 5.67, math.pi / 4),
    Pose2D(27.0, 2.5, 2.9),
]
CELL = 0.2  # [m] map and truth cells of these tests
SPAN = 40.0  # [m] the test maps reach SPAN each way from the start pose: all of W


def small_world(walls=()) -> World:
    """3 m x 3 m, 3 x 3 sectors of 1 m."""
    return World("small", 3.0, 3.0, (3, 3), (0.0, 0.0, 1.0, 1.0), np.array(walls).reshape(-1, 4))


def map_grid(cell: float = CELL):
    n = int(round(2 * SPAN / cell))
    return (-SPAN, -SPAN), (n, n)


def map_from_truth(truth, pose: Pose2D, cell: float = CELL) -> tuple[np.ndarray, tuple]:
    """A perfect map in M: each map cell takes the truth state at its centre in W."""
    origin, shape = map_grid(cell)
    pts = cells_to_world(shape, origin, cell, pose).reshape(shape + (2,))
    occ, inside = truth.lookup(pts)
    lo = np.where(inside, np.where(occ, 2.0, -2.0), 0.0)
    return lo, origin


def w_to_map_cells(points_w: np.ndarray, pose: Pose2D, origin, cell: float):
    """Map cells (iy, ix) that hold points given in W: the inverse route of cells_to_world."""
    pm = pose.inverse().apply(points_w)
    ix = np.floor((pm[:, 0] - origin[0]) / cell).astype(int)
    iy = np.floor((pm[:, 1] - origin[1]) / cell).astype(int)
    return iy, ix


# --- frames ----------------------------------------------------------------------------


def test_cells_to_world_by_hand():
    mask = np.zeros((2, 3), dtype=bool)
    mask[1, 2] = True
    np.testing.assert_allclose(
        cells_to_world((2, 3), (-1.0, 2.0), 0.5, IDENTITY, mask), [[0.25, 2.75]]
    )
    rot = Pose2D(1.0, 2.0, math.pi / 2)
    np.testing.assert_allclose(
        cells_to_world((2, 3), (-1.0, 2.0), 0.5, rot, mask), [[1.0 - 2.75, 2.0 + 0.25]]
    )
    all_cells = cells_to_world((2, 3), (0.0, 0.0), 1.0, IDENTITY)
    np.testing.assert_allclose(all_cells[[0, 1, 3]], [[0.5, 0.5], [1.5, 0.5], [0.5, 1.5]])
    assert cells_to_world((2, 3), (0.0, 0.0), 1.0, (1.0, 0.0, 0.0), mask).tolist() == [[3.5, 1.5]]
    with pytest.raises(ValueError):
        cells_to_world((3, 3), (0.0, 0.0), 1.0, IDENTITY, mask)


# --- explored sectors ------------------------------------------------------------------


def trace_of_sectors(world: World, sectors, pose: Pose2D):
    """A trace drawn in W (a 1 m disc in the middle of each sector), taken into M."""
    origin, shape = map_grid()
    rng = np.random.default_rng(1)
    pts = []
    for s in sectors:
        x0, y0, x1, y1 = world.sector_bounds(s)
        r = rng.uniform(0.0, 1.0, 200)
        a = rng.uniform(-math.pi, math.pi, 200)
        pts.append(np.c_[(x0 + x1) / 2 + r * np.cos(a), (y0 + y1) / 2 + r * np.sin(a)])
    iy, ix = w_to_map_cells(np.vstack(pts), pose, origin, CELL)
    trace = np.zeros(shape, dtype=np.uint8)
    trace[iy, ix] = 1
    return trace, origin


@pytest.mark.parametrize("pose", POSES)
def test_explored_sectors_round_trip(pose):
    world = load_world("rooms1")
    chosen = [0, 7, 13, 23]
    trace, origin = trace_of_sectors(world, chosen, pose)
    got = explored_sectors(trace, origin, CELL, pose, world)
    assert got.dtype == bool and got.shape == (24,)
    assert np.flatnonzero(got).tolist() == chosen
    assert explored_fraction(trace, origin, CELL, pose, world) == pytest.approx(4 / 24)


def test_explored_sectors_need_the_true_start_pose():
    world = load_world("rooms1")
    pose = Pose2D(12.34, 5.67, math.pi / 4)
    trace, origin = trace_of_sectors(world, [0, 7, 13, 23], pose)
    wrong = explored_sectors(trace, origin, CELL, Pose2D(12.34, 5.67, 0.0), world)
    assert np.flatnonzero(wrong).tolist() != [0, 7, 13, 23]


def test_explored_sectors_edge_cases():
    world = small_world()
    assert not explored_sectors(np.zeros((5, 5)), (0.0, 0.0), 1.0, IDENTITY, world).any()
    off = np.ones((2, 2), dtype=bool)  # all of it 10 m outside the world
    assert not explored_sectors(off, (10.0, 10.0), 1.0, IDENTITY, world).any()
    one = np.zeros((3, 3), dtype=bool)
    one[2, 1] = True  # centre (1.5, 2.5) in M = W: sector row 2, col 1
    assert np.flatnonzero(explored_sectors(one, (0.0, 0.0), 1.0, IDENTITY, world)).tolist() == [7]
    assert explored_fraction(one, (0.0, 0.0), 1.0, IDENTITY, world) == pytest.approx(1 / 9)


def test_team_explored_fraction_is_the_union():
    a = np.array([True, False, False, False])
    b = np.array([False, False, True, False])
    assert team_explored_fraction([a, b]) == pytest.approx(0.5)
    assert team_explored_fraction([a, a]) == pytest.approx(0.25)
    assert team_explored_fraction([]) == 0.0


# --- mapped area -----------------------------------------------------------------------


@pytest.mark.parametrize("pose", POSES)
def test_perfect_map_knows_all_free_area(pose):
    truth = rasterise(load_world("rooms2"), CELL)
    lo, origin = map_from_truth(truth, pose)
    assert mapped_area_fraction(lo, origin, CELL, pose, truth) == 1.0


def test_mapped_area_by_hand():
    truth = rasterise(small_world(), 0.5)  # 6 x 6 cells: the ring is wall, 16 inner free
    assert truth.free.sum() == 16
    lo = np.zeros((6, 6))
    lo[1, 1:5] = -1.0  # 4 inner cells known free
    lo[0, :] = 3.0  # the wall row known: not free area, does not count
    assert mapped_area_fraction(lo, (0.0, 0.0), 0.5, IDENTITY, truth) == pytest.approx(4 / 16)
    lo[2, 2] = 0.5  # known (as occupied, wrongly): still known area
    assert mapped_area_fraction(lo, (0.0, 0.0), 0.5, IDENTITY, truth) == pytest.approx(5 / 16)
    # the same map shifted by one cell in M, with the start pose undoing the shift
    assert mapped_area_fraction(
        lo, (-0.5, 0.0), 0.5, Pose2D(0.5, 0.0, 0.0), truth
    ) == pytest.approx(5 / 16)
    assert mapped_area_fraction(np.zeros((6, 6)), (0.0, 0.0), 0.5, IDENTITY, truth) == 0.0
    assert mapped_area_fraction(lo, (50.0, 0.0), 0.5, IDENTITY, truth) == 0.0


def test_half_a_map_knows_half_the_area():
    truth = rasterise(load_world("empty"), CELL)
    pose = Pose2D(12.34, 5.67, math.pi / 4)
    lo, origin = map_from_truth(truth, pose)
    centres = cells_to_world(lo.shape, origin, CELL, pose).reshape(lo.shape + (2,))
    lo[centres[..., 0] >= 15.0] = 0.0
    assert mapped_area_fraction(lo, origin, CELL, pose, truth) == pytest.approx(0.5, abs=0.01)


# --- map accuracy ----------------------------------------------------------------------


@pytest.mark.parametrize("pose", POSES)
@pytest.mark.parametrize("tolerance", [0, 1])
def test_perfect_map_is_accurate(pose, tolerance):
    truth = rasterise(load_world("rooms1"), CELL)
    lo, origin = map_from_truth(truth, pose)
    assert map_accuracy(lo, origin, CELL, pose, truth, tolerance_cells=tolerance) == 1.0


def test_flipped_cells_lower_accuracy_exactly():
    truth = rasterise(load_world("empty"), CELL)
    pose = Pose2D(3.3, 17.1, -0.4)
    lo, origin = map_from_truth(truth, pose)
    centres = cells_to_world(lo.shape, origin, CELL, pose).reshape(lo.shape + (2,))
    inside = (
        (centres[..., 0] >= 0)
        & (centres[..., 0] <= 30)
        & (centres[..., 1] >= 0)
        & (centres[..., 1] <= 20)
    )
    n_known = int((inside & (lo != 0)).sum())
    # flip 100 free cells in the open middle, far from any wall: each is a mismatch
    middle = np.flatnonzero(
        ((np.abs(centres[..., 0] - 15) < 5) & (np.abs(centres[..., 1] - 10) < 5)).ravel()
    )
    flip = np.random.default_rng(3).choice(middle, 100, replace=False)
    lo.flat[flip] = 1.0
    expected = 1.0 - 100 / n_known
    assert map_accuracy(lo, origin, CELL, pose, truth) == pytest.approx(expected, abs=1e-12)
    lo.flat[flip[:50]] = -1.0
    assert map_accuracy(lo, origin, CELL, pose, truth) == pytest.approx(1 - 50 / n_known)


def test_accuracy_tolerance_by_hand():
    truth = rasterise(small_world(), 0.5)  # ring of wall cells around 4 x 4 free
    lo = np.zeros((6, 6))
    lo[1, 1] = 1.0  # says occupied, one cell inside the wall ring: off by one cell
    lo[3, 3] = 1.0  # says occupied in the open middle: wrong at any small tolerance
    lo[0, 3] = 1.0  # a wall cell, right
    lo[2, 2] = -1.0  # free, right
    acc = {k: map_accuracy(lo, (0.0, 0.0), 0.5, IDENTITY, truth, tolerance_cells=k) for k in (0, 1)}
    assert acc[0] == pytest.approx(2 / 4)
    assert acc[1] == pytest.approx(3 / 4)
    # a free claim on the wall ring is right within one cell (free cells are next to it)
    lo2 = np.zeros((6, 6))
    lo2[0, 3] = -1.0
    assert map_accuracy(lo2, (0.0, 0.0), 0.5, IDENTITY, truth, tolerance_cells=0) == 0.0
    assert map_accuracy(lo2, (0.0, 0.0), 0.5, IDENTITY, truth, tolerance_cells=1) == 1.0
    with pytest.raises(ValueError):
        map_accuracy(lo, (0.0, 0.0), 0.5, IDENTITY, truth, tolerance_cells=-1)


def test_accuracy_outside_the_world():
    truth = rasterise(small_world(), 0.5)
    lo = np.zeros((1, 4))
    lo[0, 0] = 2.0  # centre (-0.25, 1.25): just outside the left wall, counts against it
    lo[0, 3] = 2.0  # centre (1.25, 1.25): free in truth two cells from the wall, wrong
    assert map_accuracy(lo, (-0.5, 1.0), 0.5, IDENTITY, truth) == pytest.approx(0.5)
    # strict tolerance: the outside cell is left out
    assert map_accuracy(lo, (-0.5, 1.0), 0.5, IDENTITY, truth, tolerance_cells=0) == 0.0
    # far away: nothing lands in the world
    assert math.isnan(map_accuracy(lo, (-40.0, 1.0), 0.5, IDENTITY, truth))


def test_accuracy_is_nan_when_nothing_is_known():
    truth = rasterise(small_world(), 0.5)
    assert math.isnan(map_accuracy(np.zeros((6, 6)), (0.0, 0.0), 0.5, IDENTITY, truth))
    assert math.isnan(map_accuracy(np.zeros((0, 0)), (0.0, 0.0), 0.5, IDENTITY, truth))


# --- SE and SI -------------------------------------------------------------------------


def visits(rows: list[str]) -> np.ndarray:
    """A visit matrix from strings: one string per tick, one character per sector."""
    return np.array([[c == "x" for c in r] for r in rows], dtype=bool)


def test_exploration_time():
    v = visits(["x..", ".x.", "...", "..x", "xxx"])
    assert exploration_time(v) == 3
    assert exploration_time(visits(["xxx", "..."])) == 0
    assert exploration_time(visits(["x..", "x..", ".x."])) is None
    assert exploration_time(np.zeros((0, 3), dtype=bool)) is None
    with pytest.raises(ValueError):
        exploration_time(np.zeros(3, dtype=bool))


def test_surveillance_interval():
    v = visits(
        [
            "x.",
            "x.",
            "xx",
            "x.",
            "x.",
            "xx",
        ]
    )
    # sector 0 every tick: 1; sector 1 at 2 and 5: gap from tick 0 is 2, then 3
    assert surveillance_interval(v) == 3
    assert surveillance_interval(v[:, :1]) == 1
    # a sector never visited waits the whole run, ticks 0..5
    assert surveillance_interval(np.c_[v, np.zeros(6, dtype=bool)]) == 5


def test_surveillance_interval_counts_the_ends():
    assert surveillance_interval(visits([".", ".", ".", ".", "x", "x"])) == 4  # wait for first
    assert surveillance_interval(visits(["x"] + ["."] * 9)) == 9  # time since the last
    assert surveillance_interval(visits(["x", ".", ".", "x", ".", "x"])) == 3
    assert surveillance_interval(visits(["x"])) == 0
    assert surveillance_interval(np.zeros((0, 4), dtype=bool)) == 0
    with pytest.raises(ValueError):
        surveillance_interval(np.zeros(3, dtype=bool))


def test_surveillance_interval_against_a_loop():
    rng = np.random.default_rng(5)
    v = rng.random((300, 7)) < 0.05
    expected = 0
    for s in range(7):
        ticks = [0, *np.flatnonzero(v[:, s]).tolist(), 299]
        expected = max(expected, max(b - a for a, b in zip(ticks, ticks[1:], strict=False)))
    assert surveillance_interval(v) == expected


def test_explored_curve_kept_tile_by_tile_equals_the_whole_layer():
    """The exploration curve (the summary's, the recorder's stats) keeps each trace tile's
    sectors from snapshot to snapshot; after every snapshot (tiles changed, the layer's box
    growing down and left, a keyframe) it gives exactly what the whole layer gives."""
    from swarm.core import metrics
    from swarm.core.snapshot import TileMap
    from swarm.core.world import load_world

    world = load_world("rooms1")
    tc, c = 32, 0.1
    rng = np.random.default_rng(7)
    start = Pose2D(4.2, 3.1, 0.7)
    tm, cache = TileMap(tc, c), metrics.TraceSectors()
    seen = set()
    for step in range(40):
        keyframe = step == 25
        n = 12 if keyframe else int(rng.integers(1, 4))
        # tiles around the start, sometimes further down and left (the box's corner moves)
        reach = 2 + step // 8
        keys = {(int(rng.integers(-reach, 4)), int(rng.integers(-reach, 4))) for _ in range(n)}
        tiles = []
        for tx, ty in sorted(keys):
            vals = (rng.random((tc, tc)) < 0.02).astype(np.uint8)
            tiles.append(("trace", tx, ty, vals))
        tm.apply(tiles, keyframe, step)
        got = cache.explored(tm.tiles["trace"], tc, c, {(tx, ty) for _, tx, ty, _ in tiles},
                             keyframe, start, world)
        trace, corner = tm.dense("trace")
        want = metrics.explored_fraction(trace, corner, c, start, world)
        assert got == want, step
        assert np.array_equal(cache.sectors, metrics.explored_sectors(trace, corner, c, start,
                                                                      world))
        seen.add(got)
    assert len(seen) > 5  # the curve moved


# -- the mapped reading of explored ----------------------------------------------------------

def test_mapped_sectors_count_a_sector_once_its_share_of_free_cells_is_known():
    """A hand-built map on the truth's own grid (start pose = identity): sector 0 fully
    known, sector 1 exactly half (rounded up) of its free cells, sector 2 one cell short
    of half, nothing else; known occupied or free alike."""
    from swarm.core.metrics import mapped_sectors

    world = small_world()
    truth = rasterise(world, CELL)
    lo = np.zeros(truth.shape)
    free = {i: list(zip(*np.nonzero(truth.free & (truth.sector == i)), strict=True))
            for i in range(world.n_sectors)}
    half = {i: math.ceil(len(cells) / 2) for i, cells in free.items()}
    for iy, ix in free[0]:
        lo[iy, ix] = -1.0
    for n, (iy, ix) in enumerate(free[1][:half[1]]):
        lo[iy, ix] = 1.5 if n % 2 else -0.4
    for iy, ix in free[2][:half[2] - 1]:
        lo[iy, ix] = -0.4
    lo[truth.occupied] = 2.0  # walls known everywhere count for no sector
    got = mapped_sectors(lo, (0.0, 0.0), CELL, IDENTITY, truth, world.n_sectors, 0.5)
    assert got.tolist() == [True, True, False] + [False] * 6
    assert mapped_sectors(lo, (0.0, 0.0), CELL, IDENTITY, truth, world.n_sectors,
                          1.0).tolist() == [True] + [False] * 8
    low = 1 / min(len(c) for c in free.values())  # one known cell is enough
    assert mapped_sectors(lo, (0.0, 0.0), CELL, IDENTITY, truth, world.n_sectors,
                          low).tolist() == [True, True, True] + [False] * 6
    with pytest.raises(ValueError, match="threshold"):
        mapped_sectors(lo, (0.0, 0.0), CELL, IDENTITY, truth, world.n_sectors, 0.0)


@pytest.mark.parametrize("pose", POSES[:2])
def test_mapped_sectors_of_a_perfect_map_are_every_sector_with_free_cells(pose):
    """At any start pose a perfect map represents every sector that has free cells, and a
    sector walled solid (no free cell) is never represented; an empty map none."""
    from swarm.core.metrics import mapped_sectors

    world = load_world("rooms1")
    truth = rasterise(world, CELL)
    lo, origin = map_from_truth(truth, pose)
    got = mapped_sectors(lo, origin, CELL, pose, truth, world.n_sectors, 1.0)
    has_free = np.bincount(truth.sector[truth.free], minlength=world.n_sectors) > 0
    assert got.tolist() == has_free.tolist() and got.sum() == world.n_sectors
    empty = mapped_sectors(np.zeros((3, 3)), origin, CELL, pose, truth, world.n_sectors, 0.5)
    assert not empty.any()
    solid = World("solid", 2.0, 1.0, (2, 1), (0.0, 0.0, 1.0, 1.0),
                  np.array([[1.0 + x, 0.0, 1.0 + x, 1.0] for x in np.arange(0, 1.0, 0.05)]))
    st = rasterise(solid, 0.1)
    assert np.bincount(st.sector[st.free], minlength=2)[1] == 0
    full = np.full(st.shape, -1.0)
    assert mapped_sectors(full, (0.0, 0.0), 0.1, IDENTITY, st, 2, 0.01).tolist() == [True,
                                                                                   False]
