"""The merge of quantised tiles (`integration.merge_codes`) against the merge of the same
tiles as floats (`merge_tiles`): the same maps, tile versions and pending changes, bit for
bit, on randomized maps, peers and transforms."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from swarm.core import receive, share
from swarm.core.geometry import Pose2D
from swarm.core.integration import _box_window, merge_codes, merge_tiles, tile_index
from swarm.core.maps import LAYERS, RobotMap, beam_angles
from swarm.core.settings import Settings

pytestmark = pytest.mark.unit

S = Settings(robots=2)


def random_map(rng: np.random.Generator, steps: int, s: Settings = S) -> RobotMap:
    """A map written by a random walk: scans of random ranges, trace and pheromone."""
    m = RobotMap(s)
    angles = beam_angles(s)
    x, y, th = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)
    for t in range(steps):
        th += rng.normal(0.0, 0.5)
        x, y = x + 0.5 * math.cos(th), y + 0.5 * math.sin(th)
        pose = Pose2D(x, y, th)
        ranges = rng.uniform(0.3, s.laser_range * 1.2, angles.size)
        m.occupancy.update_from_scan(pose, ranges, angles)
        m.trace.mark(pose)
        m.pheromone.deposit(t, pose, ranges, angles)
        m.time = t
    return m


def random_codes(rng: np.random.Generator, tiles: int, s: Settings = S) -> receive.PeerCodes:
    """Quantised tiles of every layer at random places, any code (trace: 0 or 1), about
    a third of the cells unknown."""
    tc = s.tile_cells
    out: receive.PeerCodes = {}
    for layer in LAYERS:
        spots = rng.choice(144, size=tiles, replace=False)
        keys = [(int(k % 12) - 6, int(k // 12) - 6) for k in spots]
        top = 2 if layer == "trace" else 256
        codes = rng.integers(0, top, size=(tiles, tc, tc)).astype(np.uint8)
        codes[rng.random(codes.shape) < 0.3] = 0
        out[layer] = (keys, codes)
    return out


def grid_state(m: RobotMap) -> list:
    out = []
    for name in LAYERS:
        g = m.layer(name)
        out += [name, g.data.tobytes(), g.origin_cell, g.allocated.tobytes(),
                g.version.tobytes(), g.pending.tobytes()]
    pm = m.pheromone
    pm.stamp.match_layout(pm.grid)
    return out + [pm.stamp.data.tobytes()]


@pytest.mark.parametrize("fusion, pheromone", [("average", "mean"), ("max", "max"),
                                               ("average", "own")])
@pytest.mark.parametrize("seed", range(4))
def test_merging_codes_equals_merging_their_floats(seed, fusion, pheromone):
    """Several peers merged one after the other, each as codes and as the floats they read
    as: every layer, version, pending change and stamp the same, bit for bit."""
    s = S.replace(fusion=fusion, pheromone_fusion=pheromone)
    rng = np.random.default_rng(seed)
    fast = random_map(rng, 12, s)
    slow = copy.deepcopy(fast)
    for time in (fast.time + 3, fast.time + 9):
        fast.time = slow.time = time  # the merge brings the window to the map's time
        for _ in range(3):
            codes = random_codes(rng, int(rng.integers(1, 9)), s)
            tf = Pose2D(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
            if rng.random() < 0.25:  # an axis-aligned one: the row spans' zero slopes
                tf = Pose2D(tf.x, tf.y, float(rng.integers(-2, 3)) * math.pi / 2)
            got = merge_codes(fast, codes, tf)
            want = merge_tiles(slow, receive.code_tiles(codes, s), tf)
            assert got.changed == want.changed
            assert sum(got.changed.values()) > 0
            assert grid_state(fast) == grid_state(slow)


def test_a_layer_without_tiles_is_left_alone():
    rng = np.random.default_rng(7)
    m = random_map(rng, 6)
    before = grid_state(m)
    codes = random_codes(rng, 3)
    stats = merge_codes(m, {"trace": codes["trace"]}, Pose2D(0.5, 0.2, 0.1))
    assert set(stats.changed) == {"trace"}
    after = grid_state(m)
    assert after[:12] == before[:12], "occupancy and pheromone untouched"


def test_tile_index_places_each_tile():
    index, tx0, ty0 = tile_index([(3, -1), (5, 0), (4, -2)])
    assert (tx0, ty0) == (3, -2)
    assert index.tolist() == [[-1, 2, -1], [0, -1, -1], [-1, -1, 1]]


def test_box_window_is_the_window_of_the_box_corners_moved():
    """The window a peer's box covers: its corners through `Pose2D.apply`, floored to
    cells a cell wider each way, on many random boxes and transforms."""
    rng = np.random.default_rng(11)
    for _ in range(300):
        ix0, iy0 = (int(v) for v in rng.integers(-400, 400, 2))
        w, h = (int(v) * S.tile_cells for v in rng.integers(1, 6, 2))
        t = Pose2D(*rng.uniform(-30, 30, 2), rng.uniform(-math.pi, math.pi))
        mine, want = RobotMap(S).occupancy.grid, RobotMap(S).occupancy.grid
        corners = np.array([[ix0, iy0], [ix0 + w, iy0], [ix0, iy0 + h], [ix0 + w, iy0 + h]],
                           dtype=np.float64) * want.cell_size
        pts = t.apply(corners)
        lo = np.floor(pts.min(axis=0) / want.cell_size).astype(int) - 1
        hi = np.floor(pts.max(axis=0) / want.cell_size).astype(int) + 1
        expect = want.window(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
        rows, cols, wx0, wy0, inv = _box_window(mine, ix0, iy0, w, h, t)
        assert (rows, cols, wx0, wy0) == expect and mine.data.shape == want.data.shape
        back = t.inverse()
        assert inv == (back.x, back.y, math.cos(back.theta), math.sin(back.theta))


def test_code_values_read_as_dequantised_tiles():
    q = np.arange(256, dtype=np.uint8)
    occ, ph = receive.code_values(S.l_max)
    np.testing.assert_array_equal(occ, share.dequantise("occupancy", q, S.l_max))
    np.testing.assert_array_equal(ph, share.dequantise("pheromone", q, S.l_max))
    assert occ.dtype == np.float32 and ph.dtype == np.float64 and np.isnan(ph[0])
