"""Every ROS 2 payload of a run decodes with rosbags' CDR deserializer to the expected values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from swarm.core.messages import MapSnapshot, RobotTruth, RunInfo, Sense, Truth
from swarm.core.settings import Settings
from swarm.core.snapshot import encode_tiles
from swarm.core.tiles import Tile
from swarm.ros2 import msgs
from swarm.ros2.translate import Translator, run_topics

pytestmark = pytest.mark.unit

STORE = get_typestore(Stores.ROS2_JAZZY)
S = Settings(robots=2, dt=0.1, laser_beams=5, laser_fov=180.0, laser_range=8.0)


def decode(out):
    assert out.data[:4] == b"\x00\x01\x00\x00"  # CDR, little endian
    return STORE.deserialize_cdr(out.data, out.msgtype)


def translator(**kw) -> Translator:
    tr = Translator(**kw)
    tr.handle("world/info", RunInfo(run_id="r1", settings=S.to_dict(), world="", tick=0).encode())
    assert tr.settings == S
    return tr


def sense(t: int, k: int, pose=(1.0, 2.0, 0.5), ranges=(1.0, 2.5, 8.0, 3.0, 8.0)) -> bytes:
    return Sense(t=t, robot=k, pose=pose, ranges=np.asarray(ranges, dtype=np.float32),
                 neighbours=(), collided=False, final=False).encode()


def by_topic(outs) -> dict:
    return {o.topic: o for o in outs}


def test_a_sense_gives_clock_static_frames_scan_odom_and_tf() -> None:
    tr = translator()
    outs = by_topic(tr.handle("robot/1/sense", sense(30, 1)))
    assert set(outs) == {"/clock", "/tf_static", "/robot_1/scan", "/robot_1/odom", "/tf"}
    assert {o.stamp_ns for o in outs.values()} == {3_000_000_000}
    clock = decode(outs["/clock"]).clock
    assert (clock.sec, clock.nanosec) == (3, 0)
    scan = decode(outs["/robot_1/scan"])
    assert scan.header.frame_id == "robot_1/base_link"
    assert (scan.header.stamp.sec, scan.header.stamp.nanosec) == (3, 0)
    assert scan.angle_min == pytest.approx(-math.pi / 2) and scan.angle_max == pytest.approx(
        math.pi / 2)
    assert scan.angle_increment == pytest.approx(math.pi / 4)
    assert (scan.range_min, scan.range_max, scan.scan_time) == (0.0, 8.0, pytest.approx(0.1))
    # a beam at the laser's range had no return: +inf (REP-117)
    assert scan.ranges.tolist() == [1.0, 2.5, math.inf, 3.0, math.inf]
    odom = decode(outs["/robot_1/odom"])
    assert (odom.header.frame_id, odom.child_frame_id) == ("robot_1/odom", "robot_1/base_link")
    p = odom.pose.pose
    assert (p.position.x, p.position.y) == (1.0, 2.0)
    assert msgs.yaw_of(p.orientation) == pytest.approx(0.5)
    tf = decode(outs["/tf"]).transforms
    assert [(x.header.frame_id, x.child_frame_id) for x in tf] == [("robot_1/odom",
                                                                     "robot_1/base_link")]
    assert tf[0].transform.translation.x == 1.0
    static = decode(outs["/tf_static"]).transforms
    assert [(x.header.frame_id, x.child_frame_id, x.transform.rotation.w) for x in static] == \
        [("robot_1/map", "robot_1/odom", 1.0)]


def test_odometry_twist_is_the_motion_since_the_last_sense_and_clock_ticks_once() -> None:
    tr = translator()
    tr.handle("robot/0/sense", sense(10, 0, pose=(0.0, 0.0, 0.0)))
    outs = by_topic(tr.handle("robot/0/sense", sense(12, 0, pose=(0.1, 0.0, 0.04))))
    twist = decode(outs["/robot_0/odom"]).twist.twist
    assert twist.linear.x == pytest.approx(0.5) and twist.angular.z == pytest.approx(0.2)
    assert "/tf_static" not in outs  # robot 0's static frame went out once
    again = by_topic(tr.handle("robot/1/sense", sense(12, 1)))
    assert "/clock" not in again  # tick 12's clock went out with robot 0's sense


def test_a_map_snapshot_gives_occupancy_and_pheromone_grids() -> None:
    tr = translator()
    tc = S.tile_cells
    occ = np.zeros((tc, tc), dtype=np.float32)
    occ[0, 0], occ[0, 1], occ[5, 3] = 10.0, -10.0, 0.0
    occ[1, 2] = 0.4  # p = 1 / (1 + e^-0.4) = 0.599 -> 60 %
    tau = np.full((tc, tc), np.nan, dtype=np.float32)
    tau[2, 2], tau[3, 3] = 0.25, 1.0
    tiles = [Tile("occupancy", -1, 2, occ), Tile("occupancy", 0, 2, np.zeros_like(occ)),
             Tile("pheromone", -1, 2, tau)]
    snap = MapSnapshot(t=40, robot=1, keyframe=True, pose=(0.0, 0.0, 0.0), map_time=40,
                       tiles=encode_tiles(tiles), tile_count=len(tiles))
    outs = by_topic(tr.handle("robot/1/map", snap.encode()))
    assert set(outs) == {"/robot_1/map", "/robot_1/pheromone"}
    grid = decode(outs["/robot_1/map"])
    assert grid.header.frame_id == "robot_1/map"
    assert (grid.info.width, grid.info.height) == (2 * tc, tc)
    assert grid.info.resolution == pytest.approx(S.cell_size)
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == \
        (pytest.approx(-tc * S.cell_size), pytest.approx(2 * tc * S.cell_size))
    cells = grid.data.reshape(tc, 2 * tc)  # row 0 is the lowest y
    assert (cells[0, 0], cells[0, 1], cells[1, 2], cells[5, 3]) == (100, 0, 60, -1)
    assert (cells[:, tc:] == -1).all()  # log-odds 0: unknown
    ph = decode(outs["/robot_1/pheromone"])
    assert (ph.info.width, ph.info.height) == (tc, tc)
    pcells = ph.data.reshape(tc, tc)
    assert (pcells[2, 2], pcells[3, 3], pcells[0, 0]) == (25, 100, -1)


def test_truth_adds_the_true_starts_to_tf_static_only_when_asked() -> None:
    truth = Truth(t=5, robots=(RobotTruth(0, 3.0, 4.0, 0.1, True, 0, False),),
                  starts=((0, 2.0, 1.0, math.pi / 2), (1, 5.0, 1.0, 0.0)), links=()).encode()
    assert translator().handle("world/truth", truth) == []
    tr = translator(truth=True)
    (out,) = tr.handle("world/truth", truth)
    tfs = decode(out).transforms
    assert [(t.header.frame_id, t.child_frame_id) for t in tfs] == \
        [("world", "robot_0/map"), ("world", "robot_1/map")]
    assert msgs.yaw_of(tfs[0].transform.rotation) == pytest.approx(math.pi / 2)
    assert tr.handle("world/truth", truth) == []  # nothing new: not sent again


def test_malformed_and_foreign_messages_are_dropped_and_counted() -> None:
    tr = Translator()
    assert tr.handle("robot/0/sense", sense(1, 0)) == []  # no run info yet
    tr = translator()
    assert tr.handle("robot/0/sense", b"\x93garbage") == []
    assert tr.handle("robot/0/sense", sense(1, 1)) == []  # robot 1's sense on robot 0's key
    assert tr.handle("robot/7/sense", sense(1, 7)) == []  # no such robot
    assert tr.rejected == {"msgpack": 1, "sender": 1, "robot-id": 1}


def test_topics_of_a_run_with_a_namespace() -> None:
    names = [t.name for t in run_topics(2, "/run_a")]
    assert names[:3] == ["/run_a/clock", "/run_a/tf", "/run_a/tf_static"]
    assert "/run_a/robot_1/pheromone" in names and len(names) == 3 + 2 * 4
    latched = {t.name for t in run_topics(1) if t.qos.transient_local}
    assert latched == {"/tf_static", "/robot_0/map", "/robot_0/pheromone"}
    with pytest.raises(ValueError, match="--ros2-namespace"):
        run_topics(1, "run a")
