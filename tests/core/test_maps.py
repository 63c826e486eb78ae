"""Tiled grid and map layers: occupancy, pheromone (equations 3-6), trace (swarm/grid.py,
swarm/maps.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core.geometry import Pose2D
from swarm.core.grid import TileGrid
from swarm.core.maps import (
    OccupancyGrid,
    PheromoneMap,
    RobotMap,
    TraceLayer,
    beam_angles,
    layers_digest,
)
from swarm.core.settings import Settings

pytestmark = pytest.mark.unit

S = Settings()
ANGLES = beam_angles(S)
ORIGIN = Pose2D(0.05, 0.05, 0.0)  # centre of cell (0, 0), facing +x


def cells(*ixy):
    return np.array([c[0] for c in ixy]), np.array([c[1] for c in ixy])


# -- TileGrid -----------------------------------------------------------------------------

def test_beam_angles_span_the_field_of_view():
    assert ANGLES.size == 181
    assert ANGLES[0] == pytest.approx(-math.pi / 2) and ANGLES[-1] == pytest.approx(math.pi / 2)


def test_grid_growth_keeps_data():
    g = TileGrid(0.1, 4, np.float32, 0.0)
    a = np.arange(16, dtype=np.float32).reshape(4, 4)
    g.set_tile(0, 0, a)
    g.set_tile(-3, 5, a + 100)  # grows left and up
    g.set_tile(6, -4, a + 200)  # grows right and down
    np.testing.assert_array_equal(g.tile(0, 0), a)
    np.testing.assert_array_equal(g.tile(-3, 5), a + 100)
    np.testing.assert_array_equal(g.tile(6, -4), a + 200)
    assert sorted((tx, ty) for tx, ty, _ in g.tiles()) == [(-3, 5), (0, 0), (6, -4)]
    assert g.bounds() == (-3, -4, 6, 5)
    # cell access with negative indices: cell (-12, 20) is tile (-3, 5)'s first cell
    assert g.get(np.array([-12]), np.array([20]))[0] == 100
    assert g.get(np.array([10_000]), np.array([0]))[0] == 0.0  # outside storage: fill


@hsettings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-6, 6), st.integers(-6, 6), st.integers(0, 100)),
                min_size=1, max_size=25))
def test_grid_matches_a_dict_model(writes):
    g = TileGrid(1.0, 4, np.int64, -1)
    model: dict[tuple[int, int], int] = {}
    count: dict[tuple[int, int], int] = {}
    for tx, ty, v in writes:
        g.set_tile(tx, ty, np.full((4, 4), v))
        model[(tx, ty)] = v
        count[(tx, ty)] = count.get((tx, ty), 0) + 1
    assert {(tx, ty): ver for tx, ty, ver in g.tiles()} == count
    for (tx, ty), v in model.items():
        assert (g.tile(tx, ty) == v).all()
    arr, corner = g.dense()
    tx0 = min(k[0] for k in model)
    ty0 = min(k[1] for k in model)
    assert corner == (tx0 * 4.0, ty0 * 4.0)
    for ty in range(ty0, max(k[1] for k in model) + 1):
        for tx in range(tx0, max(k[0] for k in model) + 1):
            block = arr[(ty - ty0) * 4:(ty - ty0 + 1) * 4, (tx - tx0) * 4:(tx - tx0 + 1) * 4]
            assert (block == model.get((tx, ty), -1)).all()


def test_versions_bump_only_on_change():
    g = TileGrid(0.1, 4, np.float32, 0.0)
    rows, cols, wx0, wy0 = g.window(0, 0, 5, 5)  # cells 0..7: tiles (0..1, 0..1)
    assert (wx0, wy0) == (0, 0)
    view = g.data[rows, cols]
    assert view.shape == (8, 8)
    before = view.copy()
    view[1, 1] = 3.0  # tile (0, 0)
    g.touch(rows, cols, view != before)
    assert dict(((tx, ty), v) for tx, ty, v in g.tiles()) == {(0, 0): 1}
    g.touch(rows, cols, np.zeros((8, 8), dtype=bool))  # nothing changed
    assert dict(((tx, ty), v) for tx, ty, v in g.tiles()) == {(0, 0): 1}
    view[5, 6] = 1.0  # tile (1, 1)
    g.touch(rows, cols, view != before)
    assert dict(((tx, ty), v) for tx, ty, v in g.tiles()) == {(0, 0): 2, (1, 1): 1}


def test_note_change_bumps_on_first_touch_then_past_epsilon():
    g = TileGrid(0.1, 4, np.float32, 0.0, epsilon=0.5)
    rows, cols, _, _ = g.window(0, 0, 3, 3)

    def versions():
        return {(tx, ty): v for tx, ty, v in g.tiles()}

    small = np.zeros((4, 4))
    small[0, 0] = small[3, 3] = 0.2  # per tile, the largest change counts: 0.2
    g.note_change(rows, cols, np.zeros((4, 4)))
    assert versions() == {}  # no change, no tile
    g.note_change(rows, cols, small)
    assert versions() == {(0, 0): 1}  # first touch: always a new tile
    g.note_change(rows, cols, small)
    g.note_change(rows, cols, small)
    assert versions() == {(0, 0): 1}  # 0.4 < epsilon: within the dead band
    g.note_change(rows, cols, small)
    assert versions() == {(0, 0): 2}  # 0.6 >= epsilon
    g.note_change(rows, cols, np.zeros((4, 4)))
    assert versions() == {(0, 0): 2}


def test_dense_returns_fill_outside_allocated_tiles():
    g = TileGrid(0.5, 4, np.float64, np.nan)
    g.set_tile(0, 0, np.ones((4, 4)))
    g.set_tile(2, 1, np.full((4, 4), 2.0))
    rows, cols, _, _ = g.window(4, 0, 7, 3)  # tile (1, 0): storage, never allocated
    g.data[rows, cols] = 9.0
    arr, corner = g.dense()
    assert arr.shape == (8, 12) and corner == (0.0, 0.0)
    assert (arr[0:4, 0:4] == 1).all() and (arr[4:8, 8:12] == 2).all()
    assert np.isnan(arr[0:4, 4:8]).all()  # not the 9.0 in storage
    assert np.isnan(arr[4:8, 0:8]).all()
    empty, at = TileGrid(0.1, 4, np.float32, 0.0).dense()
    assert empty.shape == (0, 0) and at == (0.0, 0.0)


def test_cell_of_floors_negative_coordinates():
    g = TileGrid(0.1, 4, np.float32, 0.0)
    ix, iy = g.cell_of(np.array([[-0.05, 0.05], [0.25, -0.15]]))
    assert ix.tolist() == [-1, 2] and iy.tolist() == [0, -2]


# -- occupancy ------------------------------------------------------------------------------

def test_occupancy_free_along_the_beam_occupied_at_the_hit():
    occ = OccupancyGrid(S)
    ranges = np.full(ANGLES.size, S.laser_range)
    ranges[90] = 2.0  # the beam straight ahead hits at x = 2.05: cell (20, 0)
    occ.update_from_scan(ORIGIN, ranges, ANGLES)
    g = occ.grid
    assert g.get(*cells((20, 0)))[0] == np.float32(S.l_occ)
    assert (g.get(np.arange(0, 20), np.zeros(20, int)) == np.float32(S.l_free)).all()
    assert g.get(*cells((-5, 0)))[0] == 0  # behind the robot: unknown
    assert g.get(*cells((90, 0)))[0] == 0  # past max range: unknown
    # only one cell is occupied: max-range beams mark no hit
    arr, _ = g.dense()
    assert np.count_nonzero(arr > 0) == 1


def test_occupancy_clamps_and_saturated_scans_do_not_bump_versions():
    occ = OccupancyGrid(S)
    ranges = np.full(ANGLES.size, 3.0)
    for _ in range(30):
        occ.update_from_scan(ORIGIN, ranges, ANGLES)
    arr, _ = occ.grid.dense()
    assert arr.max() == np.float32(S.l_max) and arr.min() == np.float32(-S.l_max)
    versions = {(tx, ty): v for tx, ty, v in occ.grid.tiles()}
    occ.update_from_scan(ORIGIN, ranges, ANGLES)
    assert {(tx, ty): v for tx, ty, v in occ.grid.tiles()} == versions


def test_occupancy_in_a_turned_frame():
    """Heading pi/2: the beam ahead runs up the y axis."""
    occ = OccupancyGrid(S)
    ranges = np.full(ANGLES.size, S.laser_range)
    ranges[90] = 1.0
    occ.update_from_scan(Pose2D(0.05, 0.05, math.pi / 2), ranges, ANGLES)
    assert occ.grid.get(*cells((0, 10)))[0] == np.float32(S.l_occ)
    assert occ.grid.get(*cells((0, 5)))[0] == np.float32(S.l_free)


# -- pheromone: equations 3-6 ---------------------------------------------------------------

def gamma_at(ix: int, iy: int, pose: Pose2D = ORIGIN, s: Settings = S) -> float:
    """Gamma of equation 4 at a cell centre: delta exp(-|q - q_k|^2 / sigma^2)."""
    dx = (ix + 0.5) * s.cell_size - pose.x
    dy = (iy + 0.5) * s.cell_size - pose.y
    return s.delta * math.exp(-(dx * dx + dy * dy) / s.sigma ** 2)


def test_unknown_cells_read_tau0():
    pm = PheromoneMap(S)
    np.testing.assert_array_equal(pm.value_at(*cells((0, 0), (-50, 7)), 123), [S.tau0] * 2)
    np.testing.assert_array_equal(pm.sample(np.array([[3.0, -4.0]]), 0), [S.tau0])


def test_deposit_and_evaporation_follow_the_equations():
    pm = PheromoneMap(S)
    free = np.full(ANGLES.size, S.laser_range)
    keep = 1.0 - S.rho
    pm.deposit(0, ORIGIN, free, ANGLES)
    q = [(20, 0), (5, 3), (40, -40)]  # 2 m ahead, near, 5.66 m off to the right front
    tau = [S.tau0 * keep + (1 - S.tau0) * gamma_at(*c) for c in q]
    np.testing.assert_allclose(pm.value_at(*cells(*q), 0), tau, rtol=1e-12)
    # not in L_t: behind the robot, past R_D
    np.testing.assert_array_equal(pm.value_at(*cells((-20, 0), (85, 0), (-3, -60)), 0),
                                  [S.tau0] * 3)
    # pure evaporation between deposits: tau(t) = tau(t-1) (1 - rho)
    np.testing.assert_allclose(pm.value_at(*cells(*q), 7), [v * keep ** 7 for v in tau],
                               rtol=1e-12)
    # a second deposit nine idle ticks later, from the same pose
    pm.deposit(10, ORIGIN, free, ANGLES)
    prev = [v * keep ** 9 for v in tau]
    tau10 = [p * keep + (1 - p) * gamma_at(*c) for p, c in zip(prev, q, strict=True)]
    np.testing.assert_allclose(pm.value_at(*cells(*q), 10), tau10, rtol=1e-12)
    assert tau10[0] > tau[0] and tau10[1] > tau[1]  # near cells gain more than evaporates


def test_walls_cut_the_sensed_area_and_hits_get_obstacle_tau():
    pm = PheromoneMap(S)
    ranges = np.full(ANGLES.size, S.laser_range)
    ranges[85:96] = 1.0  # a wall 1 m ahead, +-5 deg
    pm.deposit(0, ORIGIN, ranges, ANGLES)
    keep = 1.0 - S.rho
    # (5, 0) in front of the wall, (14, 14) at 45 deg: deposited; (20, 0) behind the wall: not
    got = pm.value_at(*cells((5, 0), (14, 14), (20, 0)), 0)
    want = [S.tau0 * keep + (1 - S.tau0) * gamma_at(5, 0),
            S.tau0 * keep + (1 - S.tau0) * gamma_at(14, 14), S.tau0]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # the laser hit at x = 1.05 holds the wall
    assert pm.value_at(*cells((10, 0)), 0)[0] == S.obstacle_tau
    assert pm.value_at(*cells((10, 0)), 5)[0] == pytest.approx(S.obstacle_tau * keep ** 5,
                                                               rel=1e-12)


def test_deposit_in_a_turned_frame_uses_the_front_half_disc():
    pm = PheromoneMap(S)
    pose = Pose2D(0.05, 0.05, math.pi)  # facing -x
    pm.deposit(0, pose, np.full(ANGLES.size, S.laser_range), ANGLES)
    keep = 1.0 - S.rho
    front = S.tau0 * keep + (1 - S.tau0) * gamma_at(-20, 0, pose)
    np.testing.assert_allclose(pm.value_at(*cells((-20, 0), (20, 0)), 0), [front, S.tau0],
                               rtol=1e-12)


def test_lazy_evaporation_equals_eager():
    rng = np.random.default_rng(7)
    lazy, eager = PheromoneMap(S), PheromoneMap(S)
    t = 0
    for k in range(80):
        t += int(rng.integers(1, 4))  # idle ticks between deposits
        a = 0.05 * k
        pose = Pose2D(6.0 * math.cos(a), 4.0 * math.sin(2 * a), float(rng.uniform(-3, 3)))
        ranges = np.where(rng.random(ANGLES.size) < 0.3, rng.uniform(0.5, 8.0, ANGLES.size),
                          S.laser_range)
        lazy.deposit(t, pose, ranges, ANGLES)
        eager.deposit(t, pose, ranges, ANGLES)
        eager.evaporate_eager(t)
    end = t + 40
    eager.evaporate_eager(end)
    assert (eager.stamp.data == end).all()
    g = lazy.grid
    ox, oy = g.origin_cell
    iy, ix = np.indices(g.data.shape)
    ix, iy = ix.ravel() + ox, iy.ravel() + oy
    want = eager.value_at(ix, iy, end)
    np.testing.assert_allclose(lazy.value_at(ix, iy, end), want, rtol=1e-12, atol=0)
    assert (want != S.tau0).sum() > 10_000  # the comparison covers a real trail
    # materialising the lazy map gives the same stored values
    lazy.stamp.match_layout(lazy.grid)
    vals = lazy.materialize(slice(0, g.data.shape[0]), slice(0, g.data.shape[1]), end)
    np.testing.assert_allclose(vals, eager.grid.data, rtol=1e-12, atol=0)


def test_dense_at_equals_value_at():
    pm = PheromoneMap(S)
    pm.deposit(0, ORIGIN, np.full(ANGLES.size, S.laser_range), ANGLES)
    arr, corner = pm.dense_at(30)
    assert arr.size > 0
    c = S.cell_size
    ix0, iy0 = round(corner[0] / c), round(corner[1] / c)
    iy, ix = np.indices(arr.shape)
    want = pm.grid.get(ix.ravel() + ix0, iy.ravel() + iy0) * (1 - S.rho) ** 30
    np.testing.assert_allclose(arr.ravel(), want.astype(np.float32), rtol=1e-6)


# -- trace and the whole map ----------------------------------------------------------------

def test_trace_marks_the_robot_disc_once():
    tr = TraceLayer(S)
    pose = Pose2D(1.0, 1.0, 0.3)
    tr.mark(pose)
    arr, corner = tr.grid.dense()
    iy, ix = np.nonzero(arr)
    cx = corner[0] + (ix + 0.5) * S.cell_size - pose.x
    cy = corner[1] + (iy + 0.5) * S.cell_size - pose.y
    assert (np.hypot(cx, cy) <= S.robot_radius + 1e-12).all()
    assert len(ix) == 16  # the cells whose centre lies within 0.22 m of (1, 1)
    versions = list(tr.grid.tiles())
    tr.mark(pose)
    assert list(tr.grid.tiles()) == versions


def test_layers_digest_sees_every_change():
    a = np.full((4, 4), np.nan, dtype=np.float32)
    layers = {"occupancy": (np.zeros((4, 4), np.float32), (0.0, 0.0)),
              "pheromone": (a, (0.0, 0.0)), "trace": (np.zeros((4, 4), np.uint8), (0.0, 0.0))}
    d = layers_digest(layers)
    assert d == layers_digest({k: (v[0].copy(), v[1]) for k, v in layers.items()})  # NaN-safe
    moved = dict(layers, trace=(layers["trace"][0], (0.1, 0.0)))
    assert layers_digest(moved) != d
    b = a.copy()
    b[2, 3] = 0.5
    assert layers_digest(dict(layers, pheromone=(b, (0.0, 0.0)))) != d


def test_robot_map_digest_after_a_deposit():
    m = RobotMap(S)
    ranges = np.full(ANGLES.size, S.laser_range)
    m.occupancy.update_from_scan(ORIGIN, ranges, ANGLES)
    m.pheromone.deposit(0, ORIGIN, ranges, ANGLES)
    m.time = 0
    assert len(m.digest()) == 64
