"""Rendezvous transform, Algorithm 1's schedule, warping and fusion (swarm/integration.py)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core import metrics
from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.integration import (
    KNOWN_EPS,
    IntegrationSchedule,
    frame_transform,
    fuse_occupancy,
    merge_tiles,
    plan_shares,
)
from swarm.core.maps import RobotMap, beam_angles
from swarm.core.messages import Neighbour
from swarm.core.sensing import rendezvous
from swarm.core.settings import Settings
from swarm.core.snapshot import decode_tiles, encode_tiles, map_tiles
from swarm.core.tiles import Tile
from swarm.core.world import parse_world, rasterise, ray_cast

pytestmark = pytest.mark.unit

coord = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)


def measure(p_i: Pose2D, p_j: Pose2D) -> tuple[float, float, float]:
    """Range, bearing of j in i's body frame, bearing of i in j's body frame (ground truth)."""
    dx, dy = p_j.x - p_i.x, p_j.y - p_i.y
    return (math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - p_i.theta),
            wrap_angle(math.atan2(-dy, -dx) - p_j.theta))


# -- frame_transform against ground truth ---------------------------------------------

@hsettings(deadline=None)
@given(poses, poses, poses, poses, st.tuples(coord, coord))
def test_frame_transform_equals_ground_truth(s_i, s_j, p_i, p_j, q):
    """T(M_i <- M_j) from own-frame poses and the rendezvous is S_i^-1 * S_j."""
    d, b_ij, b_ji = measure(p_i, p_j)
    assume(d > 1e-2)
    own_i = s_i.inverse() * p_i
    own_j = s_j.inverse() * p_j
    t = frame_transform(own_i, own_j, d, b_ij, b_ji)
    truth = s_i.inverse() * s_j
    assert abs(t.x - truth.x) < 1e-9
    assert abs(t.y - truth.y) < 1e-9
    assert abs(wrap_angle(t.theta - truth.theta)) < 1e-9
    # a point of M_j lands where the world says it is in M_i
    q = np.array(q)
    want = s_i.inverse().apply(s_j.apply(q))
    np.testing.assert_allclose(t.apply(q), want, rtol=0, atol=1e-9)


def test_frame_transform_hand_example():
    """i at the origin of M_i facing +x sees j 2 m ahead, facing back at i: j's frame is
    M_i shifted 2 m and turned by pi."""
    t = frame_transform(Pose2D(0, 0, 0), Pose2D(0, 0, 0), 2.0, 0.0, 0.0)
    assert t.x == pytest.approx(2.0) and t.y == pytest.approx(0.0, abs=1e-12)
    assert abs(wrap_angle(t.theta - math.pi)) < 1e-12


def test_frame_transform_is_inverse_of_the_other_side():
    s_i, s_j = Pose2D(1.0, 2.0, 0.3), Pose2D(-4.0, 7.0, -2.0)
    p_i, p_j = Pose2D(3.0, 3.0, 1.0), Pose2D(5.0, -1.0, 2.5)
    d, b_ij, b_ji = measure(p_i, p_j)
    own_i, own_j = s_i.inverse() * p_i, s_j.inverse() * p_j
    t_ij = frame_transform(own_i, own_j, d, b_ij, b_ji)
    t_ji = frame_transform(own_j, own_i, d, b_ji, b_ij)
    comp = t_ij * t_ji
    assert abs(comp.x) < 1e-9 and abs(comp.y) < 1e-9 and abs(wrap_angle(comp.theta)) < 1e-9


# -- Algorithm 1 ---------------------------------------------------------------------------

def test_schedule_waits_for_itbegin_then_spaces_by_more_than_interval():
    sch = IntegrationSchedule.from_settings(Settings())
    assert (sch.itbegin_threshold, sch.it_interval) == (100, 50)
    assert not any(sch.eligible(t, 1) for t in range(100))
    done = []
    for t in range(100, 400):
        if sch.eligible(t, 1):
            sch.record(t, 1)
            done.append(t)
    assert done == [100, 151, 202, 253, 304, 355]
    assert all(b - a > 50 for a, b in zip(done, done[1:], strict=False))


def test_plan_shares_is_each_robots_schedule_over_its_peers_in_range():
    """The plan is, per robot in id order, its peers in range (ascending) that its
    schedule finds eligible, each recorded: the schedule's own `eligible` and `record`."""
    rng = np.random.default_rng(4)
    robots = list(range(7))
    plans = {k: IntegrationSchedule(20, 5) for k in robots}
    mine = {k: IntegrationSchedule(20, 5) for k in robots}
    radius = 3.0
    pairs = 0
    for t in range(80):
        alive = [k for k in robots if rng.random() > 0.1]
        nbs = {k: tuple(Neighbour(int(j), float(rng.uniform(0, 5)), 0.0)
                        for j in rng.permutation(robots) if rng.random() > 0.3)
               for k in alive}
        plan = plan_shares(t, nbs, plans, radius)
        want: dict[int, list[int]] = {}
        for k in sorted(nbs):
            want[k] = []
            for n in sorted(nbs[k], key=lambda n: n.robot):
                if n.robot != k and n.range <= radius and n.robot in nbs \
                        and mine[k].eligible(t, n.robot):
                    mine[k].record(t, n.robot)
                    want[k].append(n.robot)
        assert plan.share_to == {k: tuple(v) for k, v in want.items()}, t
        assert plan.await_from == {k: tuple(sorted(i for i in want if k in want[i]))
                                   for k in nbs}
        assert {k: p.last for k, p in plans.items()} == {k: p.last for k, p in mine.items()}
        pairs += sum(map(len, want.values()))
    assert pairs > 50


def test_schedule_is_per_peer():
    sch = IntegrationSchedule(100, 50)
    sch.record(120, 1)
    assert not sch.eligible(130, 1)
    assert sch.eligible(130, 2)
    assert not sch.eligible(170, 1) and sch.eligible(171, 1)


# -- fusion ---------------------------------------------------------------------------------

def test_fuse_average_is_the_mean_of_probabilities():
    mine = np.array([0.0, 2.0, -1.0, 1.5], dtype=np.float32)
    theirs = np.array([1.0, 0.0, 1.0, 1.5], dtype=np.float32)
    out = fuse_occupancy(mine, theirs, "average", 4.0)
    sig = 1 / (1 + np.exp(-mine.astype(np.float64)))
    sig2 = 1 / (1 + np.exp(-theirs.astype(np.float64)))
    p = 0.5 * (sig + sig2)
    want = np.log(p / (1 - p))
    assert out[0] == np.float32(1.0)  # only theirs known: theirs
    np.testing.assert_allclose(out[[1, 3]], want[[1, 3]], rtol=1e-6)  # both (or theirs=0): mean
    # -1 and +1 cancel exactly: the cell stays known, with the least evidence, on mine's side
    assert out[2] == np.float32(-KNOWN_EPS)
    assert out.dtype == np.float32


def test_fuse_max_keeps_the_more_certain_and_clamps():
    mine = np.array([0.5, -3.0, 0.0], dtype=np.float32)
    theirs = np.array([-2.0, 1.0, 9.0], dtype=np.float32)
    out = fuse_occupancy(mine, theirs, "max", 4.0)
    np.testing.assert_array_equal(out, np.array([-2.0, -3.0, 4.0], dtype=np.float32))


# -- merge_tiles on hand-made tiles -------------------------------------------------------

def small_settings(**kw) -> Settings:
    return Settings(tile_cells=8, cell_size=0.1, **kw)


def test_merge_with_a_quarter_turn_moves_cells_exactly():
    s = small_settings()
    robot = RobotMap(s)
    vals = np.zeros((8, 8), dtype=np.float32)
    vals[1, 2] = 3.0  # cell ix=2, iy=1 of M_j
    vals[5, 6] = -1.0
    t = Pose2D(0.8, -0.4, math.pi / 2)  # multiples of the cell, so centres map to centres
    merge_tiles(robot, [Tile("occupancy", 0, 0, vals)], t)
    g = robot.occupancy.grid
    for (iy, ix), v in ((1, 2), 3.0), ((5, 6), -1.0):
        # centre ((ix+.5)c, (iy+.5)c) -> (0.8 - (iy+.5)c, -0.4 + (ix+.5)c)
        jx, jy = 8 - iy - 1, -4 + ix
        assert g.get(np.array([jx]), np.array([jy]))[0] == np.float32(v)
    arr, _ = g.dense()
    assert np.count_nonzero(arr) == 2


@pytest.mark.parametrize("rule, both", [("mean", 0.4), ("max", 0.6), ("own", 0.2)])
def test_pheromone_fusion_where_both_know_a_cell(rule, both):
    """`pheromone_fusion`: a robot's own 0.2 against a peer's 0.6, merged both ways; a cell
    only the peer knows is taken whatever the rule."""
    s = small_settings(pheromone_fusion=rule)
    maps = []
    for mine, theirs in ((0.2, 0.6), (0.6, 0.2)):
        robot = RobotMap(s)
        robot.time = 5
        own = np.full((8, 8), np.nan)
        own[0, 0] = mine
        robot.pheromone.grid.set_tile(0, 0, own)
        robot.pheromone.stamp.match_layout(robot.pheromone.grid)
        robot.pheromone.stamp.data[...] = 5
        peer = np.full((8, 8), np.nan, dtype=np.float32)
        peer[0, 0], peer[0, 1] = theirs, 0.9
        stats = merge_tiles(robot, [Tile("pheromone", 0, 0, peer)], Pose2D(0.0, 0.0, 0.0))
        maps.append(robot.pheromone.value_at(np.array([0, 1]), np.array([0, 0]), 5))
        assert stats.changed["pheromone"] == (1 if rule == "own" or mine > theirs and
                                              rule == "max" else 2)
    np.testing.assert_allclose(maps[0], [both, 0.9], rtol=1e-6)
    # the mean and the max leave the two robots with one map; each keeps its own under 'own'
    assert np.allclose(maps[0], maps[1], rtol=1e-6) == (rule != "own")


def test_merge_pheromone_and_trace():
    s = small_settings()
    robot = RobotMap(s)
    robot.time = 5
    mine = np.full((8, 8), np.nan)
    mine[0, 0] = 0.2
    robot.pheromone.grid.set_tile(0, 0, mine)
    robot.pheromone.stamp.match_layout(robot.pheromone.grid)
    robot.pheromone.stamp.data[...] = 5
    theirs = np.full((8, 8), np.nan, dtype=np.float32)
    theirs[0, 0] = 0.6
    theirs[0, 1] = 0.9
    trace = np.zeros((8, 8), dtype=np.uint8)
    trace[3, 3] = 1
    merge_tiles(robot, [Tile("pheromone", 0, 0, theirs), Tile("trace", 0, 0, trace)],
                Pose2D(0.0, 0.0, 0.0))
    v = robot.pheromone.value_at(np.array([0, 1, 2]), np.array([0, 0, 0]), 5)
    np.testing.assert_allclose(v, [0.4, 0.9, s.tau0], rtol=1e-6)  # mean, theirs, unknown
    assert robot.trace.grid.get(np.array([3]), np.array([3]))[0] == 1
    assert robot.trace.grid.dense()[0].sum() == 1


# -- two robots, one room, unknown frames ---------------------------------------------------

ROOMS = """\
name = "two-rooms"
width = 16.0
height = 8.0
sectors = [4, 2]
start = [0.5, 0.5, 15.5, 7.5]
walls = [[8.0, 0.0, 8.0, 5.0]]
"""
S_I = Pose2D(3.0, 3.0, 0.7)  # true start poses in W, unknown to the robots
S_J = Pose2D(13.0, 3.0, -2.1)
SCANS_I = [(2.0, 2.0), (5.0, 2.0), (2.0, 5.0), (5.0, 6.0), (3.0, 3.0)]
SCANS_J = [(10.0, 2.0), (14.0, 2.0), (12.0, 4.0), (14.0, 6.5), (10.0, 6.5), (13.0, 3.0)]
P_I = Pose2D(6.5, 6.5, 0.3)  # true poses at the rendezvous
P_J = Pose2D(9.5, 6.8, 2.0)
ONLY_J = (11.0, 0.3, 15.7, 3.0)  # part of the right room no scan of i can see [m]


def build_map(s: Settings, world, start: Pose2D, spots) -> RobotMap:
    """A robot's map from scans taken at known true poses, each expressed in its own frame."""
    m = RobotMap(s)
    angles = beam_angles(s)
    t = 0
    for x, y in spots:
        for heading in (0.0, math.pi / 2, math.pi, -math.pi / 2):
            p = Pose2D(x, y, heading)
            ranges = ray_cast(world.all_walls, np.tile([x, y], (angles.size, 1)),
                              heading + angles, s.laser_range)
            own = start.inverse() * p
            m.occupancy.update_from_scan(own, ranges, angles)
            m.trace.mark(own)
            m.pheromone.deposit(t, own, ranges, angles)
            m.time = t
            t += 1
    return m


def known_at(m: RobotMap, start: Pose2D, pts_w: np.ndarray) -> np.ndarray:
    """Whether m's occupancy knows the cells under world points."""
    ix, iy = m.occupancy.grid.cell_of(start.inverse().apply(pts_w))
    return m.occupancy.grid.get(ix, iy) != 0


def region_points(box, step: float = 0.1) -> np.ndarray:
    x0, y0, x1, y1 = box
    gx, gy = np.meshgrid(np.arange(x0, x1, step) + step / 2, np.arange(y0, y1, step) + step / 2)
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


@pytest.fixture(scope="module")
def rooms():
    s = Settings()
    world = parse_world(ROOMS, "two-rooms.toml")
    truth = rasterise(world, s.cell_size)
    m_i = build_map(s, world, S_I, SCANS_I)
    m_j = build_map(s, world, S_J, SCANS_J)
    m_i.time = m_j.time = max(m_i.time, m_j.time)  # both maps current at one tick
    nbs = rendezvous({0: P_I, 1: P_J}, {0, 1}, s.radius)
    (n_ij,), (n_ji,) = nbs[0], nbs[1]
    own_i, own_j = S_I.inverse() * P_I, S_J.inverse() * P_J
    t = frame_transform(own_i, own_j, n_ij.range, n_ij.bearing, n_ji.bearing)
    tiles, _ = map_tiles(m_j)
    wire = decode_tiles(encode_tiles(tiles), s.tile_cells, s.max_message_bytes)
    return s, world, truth, m_i, wire, t


def accuracy(m: RobotMap, s: Settings, truth, walls_only: bool = False) -> float:
    """map_accuracy of m in W through i's true start pose; `walls_only` scores just the
    cells the map says are occupied (far more sensitive to a misplaced merge)."""
    arr, corner = m.occupancy.grid.dense()
    if walls_only:
        arr = np.where(arr > 0, arr, 0)
    return metrics.map_accuracy(arr, corner, s.cell_size, S_I, truth)


def copy_map(m: RobotMap) -> RobotMap:
    return pickle.loads(pickle.dumps(m))


def test_two_robots_merge_into_a_map_that_matches_the_world(rooms):
    s, world, truth, m_i, shared, t = rooms
    merged = copy_map(m_i)
    pts = region_points(ONLY_J)
    assert not known_at(merged, S_I, pts).any()  # the premise: i never saw this part
    assert accuracy(merged, s, truth) >= 0.98
    stats = merge_tiles(merged, shared, t)
    assert stats.changed["occupancy"] > 1000
    assert accuracy(merged, s, truth) >= 0.98
    assert accuracy(merged, s, truth, walls_only=True) >= 0.98
    # the merged map knows what only j saw, at the right place in i's frame
    assert known_at(merged, S_I, pts).mean() > 0.9
    frac_i = metrics.mapped_area_fraction(m_i.occupancy.grid.dense()[0],
                                          m_i.occupancy.grid.dense()[1], s.cell_size, S_I, truth)
    arr, corner = merged.occupancy.grid.dense()
    frac = metrics.mapped_area_fraction(arr, corner, s.cell_size, S_I, truth)
    assert frac > frac_i + 0.3
    # j's trace: the cells under j's scan spots are in i's trace, in i's frame
    spots = np.array(SCANS_J)
    ix, iy = merged.trace.grid.cell_of(S_I.inverse().apply(spots))
    assert (merged.trace.grid.get(ix, iy) == 1).all()


@pytest.mark.parametrize("error", [Pose2D(0.3, 0.0, 0.0), Pose2D(0.0, -0.3, 0.0),
                                   Pose2D(0.0, 0.0, 0.05)])
def test_a_wrong_transform_fails_the_wall_accuracy_bar(rooms, error):
    """Control: a transform off by 0.3 m or 3 deg misplaces j's walls past the 98 % bar."""
    s, world, truth, m_i, shared, t = rooms
    merged = copy_map(m_i)
    merge_tiles(merged, shared, error * t)
    assert accuracy(merged, s, truth, walls_only=True) < 0.98
