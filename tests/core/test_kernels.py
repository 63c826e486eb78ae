"""The compiled kernels (`swarm.core.kernels`) against the numpy forms they replaced
(`tests/reference_impl.py`): the same maps, tile versions and ranges."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from swarm.core.geometry import Pose2D
from swarm.core.integration import assemble, warp
from swarm.core.maps import RobotMap, beam_angles
from swarm.core.settings import Settings
from swarm.core.tiles import Tile
from swarm.core.world import load_world, ray_cast
from tests import reference_impl as ref


def _scans(n: int, seed: int, s: Settings | None = None):
    """A robot's walk through rooms1: poses and the laser's ranges there."""
    world = load_world("rooms1")
    s = s or Settings()
    angles = beam_angles(s)
    rng = np.random.default_rng(seed)
    x, y, th = 4.0, 4.0, 0.3
    for t in range(n):
        th += rng.normal(0.0, 0.3)
        x = float(np.clip(x + 0.4 * math.cos(th), 1.0, world.width - 1.0))
        y = float(np.clip(y + 0.4 * math.sin(th), 1.0, world.height - 1.0))
        ranges = ref.ray_cast(world.all_walls, np.tile([x, y], (angles.size, 1)), th + angles,
                              s.laser_range)
        yield t, Pose2D(x, y, th), ranges


def _same_grid(a, b, exact: bool = True) -> None:
    assert (a.tx0, a.ty0) == (b.tx0, b.ty0)
    np.testing.assert_array_equal(a.allocated, b.allocated)
    np.testing.assert_array_equal(a.version, b.version)
    if exact:
        np.testing.assert_array_equal(a.data, b.data)
    else:
        np.testing.assert_allclose(a.data, b.data, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a.pending, b.pending, rtol=1e-6, atol=1e-9)


@pytest.mark.unit
def test_scan_update_matches_the_numpy_form_bit_for_bit():
    s = Settings()
    angles = beam_angles(s)
    fast, slow = RobotMap(s), RobotMap(s)
    for _, pose, ranges in _scans(60, seed=1):
        fast.occupancy.update_from_scan(pose, ranges, angles)
        ref.update_from_scan(slow.occupancy, pose, ranges, angles)
    _same_grid(fast.occupancy.grid, slow.occupancy.grid, exact=True)
    assert np.count_nonzero(fast.occupancy.grid.data) > 10_000  # the walk mapped a lot


@pytest.mark.unit
@pytest.mark.parametrize("fov, beams", [(180.0, 181), (270.0, 271), (90.0, 46), (360.0, 360)])
def test_deposit_matches_the_numpy_form(fov, beams):
    """Same cells, same tile versions; values to the last bits of exp. The kernel finds
    each cell's beam by comparing with the beams' half-way angles, numpy by atan2: also
    for fields of view wider and narrower than the front half-disc."""
    s = Settings(laser_fov=fov, laser_beams=beams)
    angles = beam_angles(s)
    fast, slow = RobotMap(s), RobotMap(s)
    for t, pose, ranges in _scans(60, seed=2, s=s):
        # lags past the evaporation table are computed, not looked up
        t = t if t < 50 else t + 5000
        fast.pheromone.deposit(t, pose, ranges, angles)
        ref.deposit(slow.pheromone, t, pose, ranges, angles)
    _same_grid(fast.pheromone.grid, slow.pheromone.grid, exact=False)
    np.testing.assert_array_equal(fast.pheromone.stamp.data, slow.pheromone.stamp.data)
    assert np.isnan(fast.pheromone.grid.data).sum() == np.isnan(slow.pheromone.grid.data).sum()
    # walls got obstacle_tau
    assert np.count_nonzero(fast.pheromone.grid.data == s.obstacle_tau) > 100


@pytest.mark.unit
def test_pheromone_reads_match_the_numpy_form():
    s = Settings()
    angles = beam_angles(s)
    m = RobotMap(s)
    for t, pose, ranges in _scans(30, seed=3):
        m.pheromone.deposit(t, pose, ranges, angles)
    rng = np.random.default_rng(0)
    ix = rng.integers(-50, 400, size=(40, 3))  # some outside storage
    iy = rng.integers(-50, 300, size=(40, 3))
    for t in (29, 40, 10_000):
        np.testing.assert_allclose(m.pheromone.value_at(ix, iy, t),
                                   ref.value_at(m.pheromone, ix, iy, t), rtol=1e-13)
    assert m.pheromone.value_at(ix, iy, 40).shape == (40, 3)


@pytest.mark.unit
def test_warp_matches_the_numpy_form_bit_for_bit():
    s = Settings()
    angles = beam_angles(s)
    peer, mine = RobotMap(s), RobotMap(s)
    for _, pose, ranges in _scans(20, seed=4):
        peer.occupancy.update_from_scan(pose, ranges, angles)
    g = peer.occupancy.grid
    tiles = [Tile("occupancy", tx, ty, g.tile(tx, ty)) for tx, ty, _ in g.tiles()]
    layer = assemble(tiles, s.tile_cells, 0.0, np.dtype(np.float32))
    for tf in (Pose2D(0.0, 0.0, 0.0), Pose2D(-3.7, 2.2, 2.1), Pose2D(10.05, -4.4, -0.77)):
        a = warp(mine.occupancy.grid, layer, tf)
        b = ref.warp(copy.deepcopy(mine.occupancy.grid), layer, tf)
        assert (a[0], a[1]) == (b[0], b[1])
        np.testing.assert_array_equal(a[2], b[2])
        np.testing.assert_array_equal(a[3], b[3])
        assert a[3].sum() > 1000


@pytest.mark.unit
def test_interval_sampling_matches_the_numpy_form():
    from swarm.core.ias import sample_pheromone, sample_points

    s = Settings()
    angles = beam_angles(s)
    m = RobotMap(s)
    for t, pose, ranges in _scans(40, seed=6):
        m.pheromone.deposit(t, pose, ranges, angles)
        for late in (0, 3, 5000):  # also past the decay table
            fast = sample_pheromone(m.pheromone, t + late, pose, ranges, angles, s)
            slow = m.pheromone.sample(sample_points(pose, ranges, angles, s), t + late)
            np.testing.assert_array_equal(fast, slow.mean(axis=1))
    far = Pose2D(500.0, -300.0, 1.0)  # off the map: every point reads tau0
    assert np.all(sample_pheromone(m.pheromone, 41, far, ranges, angles, s) == s.tau0)


def _grid_state(g) -> tuple:
    return (g.data.copy(), g.origin_cell, g.allocated.copy(), g.version.copy(),
            g.pending.copy())


@pytest.mark.sim
@pytest.mark.parametrize("fusion, pheromone", [("average", "mean"), ("max", "mean"),
                                               ("average", "max"), ("average", "own")])
def test_merge_matches_the_numpy_form(fusion, pheromone):
    """Two robots' maps of a walk through rooms1, merged under a few transforms: the
    compiled merge leaves every layer, tile version and pending change as numpy did."""
    from swarm.core.integration import merge_tiles
    from swarm.core.snapshot import map_tiles
    from world_server.inprocess import InProcessRun

    s = Settings(robots=2, iterations=200, seed=3, fusion=fusion, pheromone_share_step=1,
                 pheromone_fusion=pheromone)
    run = InProcessRun.create(s).run()
    me, peer = run.brains[0], run.brains[1]
    tiles = map_tiles(peer.map)[0]
    starts = [run.sim.robots[k].start for k in (0, 1)]
    truth = starts[0].inverse() * starts[1]
    # axis-aligned transforms too: the merge's row spans treat a zero slope on their own
    for tf in (truth, truth * Pose2D(0.31, -0.2, 0.05), Pose2D(-3.7, 2.2, 2.1),
               Pose2D(1.35, -0.7, 0.0), Pose2D(0.4, 2.05, math.pi / 2),
               Pose2D(-2.0, 0.3, -math.pi)):
        fast, slow = copy.deepcopy(me.map), copy.deepcopy(me.map)
        slow.time = fast.time = fast.time + 7  # the merge also brings the window to its time
        stats = merge_tiles(fast, tiles, tf)
        counts = ref.merge_tiles(slow, tiles, tf)
        assert stats.changed == counts and counts["occupancy"] > 500
        for name in ("occupancy", "pheromone", "trace"):
            a, b = _grid_state(fast.layer(name)), _grid_state(slow.layer(name))
            assert a[1] == b[1]
            for x, y in zip(a[:1] + a[2:], b[:1] + b[2:], strict=True):
                np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(fast.pheromone.stamp.data, slow.pheromone.stamp.data)


@pytest.mark.unit
def test_ray_cast_matches_the_numpy_form_on_random_scenes():
    rng = np.random.default_rng(5)
    world = load_world("rooms2")
    for _ in range(20):
        walls = np.concatenate([world.all_walls, rng.uniform(0, 20, size=(10, 4))])
        # rays from wall ends and along walls: the colinear and joint cases
        o = np.concatenate([rng.uniform(0, 20, size=(150, 2)), walls[:20, :2]])
        along = np.arctan2(walls[:20, 3] - walls[:20, 1], walls[:20, 2] - walls[:20, 0])
        a = np.concatenate([rng.uniform(-math.pi, math.pi, 150), along])
        circles = np.column_stack([rng.uniform(0, 20, (5, 2)), rng.uniform(0.1, 1, 5)])
        for c in (None, circles):
            np.testing.assert_array_equal(ray_cast(walls, o, a, 8.0, c),
                                          ref.ray_cast(walls, o, a, 8.0, c))


@pytest.mark.unit
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_tile_versions_match_the_numpy_form(dtype):
    from swarm.core.grid import TileGrid

    rng = np.random.default_rng(5)
    mine, theirs = (TileGrid(0.1, 8, np.float32, 0.0, epsilon=0.05) for _ in range(2))
    for g in (mine, theirs):
        g.ensure(-40, -40, 120, 120)  # 21 x 21 tiles
    for _ in range(300):
        r0, c0 = (int(v) for v in rng.integers(0, 14, 2))
        h, w = (int(v) for v in rng.integers(1, 8, 2))
        rows, cols = slice(r0 * 8, (r0 + h) * 8), slice(c0 * 8, (c0 + w) * 8)
        blocks = (rng.random((h, w)) * 0.04 * (rng.random((h, w)) < 0.6)).astype(dtype)
        mine.note_blocks(rows, cols, blocks)
        ref.note_blocks(theirs, rows, cols, blocks)
    assert np.array_equal(mine.version, theirs.version) and mine.version.max() > 1
    assert np.array_equal(mine.allocated, theirs.allocated)
    assert mine.pending.tobytes() == theirs.pending.tobytes()
    with pytest.raises(ValueError, match="outside"):  # never a write past the arrays
        mine.note_blocks(slice(160, 200), slice(0, 8), np.ones((5, 1)))


@pytest.mark.unit
def test_an_unbuilt_checkout_says_how_to_build_the_kernels(monkeypatch):
    import importlib
    import sys

    monkeypatch.setitem(sys.modules, "swarm.core._kernels", None)  # as if never compiled
    monkeypatch.delitem(sys.modules, "swarm.core.kernels")
    with pytest.raises(ImportError, match="make venv"):
        importlib.import_module("swarm.core.kernels")
