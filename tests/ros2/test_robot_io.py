"""A ROS 2 robot's messages as the agent's senses: resampling, REP-117, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.core.errors import MessageError
from swarm.core.maps import beam_angles
from swarm.core.settings import Settings
from swarm.ros2 import msgs, robot_io

pytestmark = pytest.mark.unit
S = Settings()
ANGLES = beam_angles(S)


def scan(ranges, a0, a1, inc=None, rmin=0.0, rmax=8.0):
    r = np.asarray(ranges, dtype=np.float32)
    t = msgs.typestore().types
    inc = (a1 - a0) / (len(r) - 1) if inc is None else inc
    msg = t[msgs.LASER_SCAN](
        header=msgs._header("robot_0/base_link", 5_000_000_000), angle_min=a0, angle_max=a1,
        angle_increment=inc, time_increment=0.0, scan_time=0.1, range_min=rmin,
        range_max=rmax, ranges=r, intensities=np.zeros(0, dtype=np.float32))
    return robot_io.decode(msgs.serialize(msg, msgs.LASER_SCAN), msgs.LASER_SCAN)


def test_same_model_is_exact():
    r = np.linspace(0.5, 7.5, S.laser_beams).astype(np.float32)
    out = robot_io.scan_to_model(scan(r, float(ANGLES[0]), float(ANGLES[-1])), ANGLES, 8.0)
    assert np.array_equal(out.ranges, r) and out.informed == S.laser_beams
    assert out.stamp_ns == 5_000_000_000 and out.nearest == pytest.approx(0.5)


def test_360_beams_over_360_degrees_resampled():
    # a wall 1 m ahead (beam 0 at angle 0), 3 m elsewhere; 360 beams, the full circle
    r = np.full(360, 3.0)
    r[[359, 0, 1]] = 1.0
    inc = 2 * math.pi / 360
    out = robot_io.scan_to_model(scan(r, 0.0, 2 * math.pi - inc, inc), ANGLES, 8.0)
    front = int(np.argmin(np.abs(ANGLES)))
    assert out.ranges[front] == pytest.approx(1.0) and out.ranges[0] == pytest.approx(3.0)
    assert out.informed == S.laser_beams
    # the same circle given as angle_max = 2 pi (n increments) is accepted too
    robot_io.scan_to_model(scan(r, 0.0, 2 * math.pi, inc), ANGLES, 8.0)


def test_mirrored_scan_reads_the_same_world():
    r = np.linspace(1.0, 5.0, S.laser_beams)
    a0, a1 = float(ANGLES[0]), float(ANGLES[-1])
    plain = robot_io.scan_to_model(scan(r, a0, a1), ANGLES, 8.0)
    mirrored = robot_io.scan_to_model(scan(r[::-1], a1, a0, -(a1 - a0) / (len(r) - 1)),
                                      ANGLES, 8.0)
    np.testing.assert_allclose(mirrored.ranges, plain.ranges, atol=1e-6)


def test_rep117_per_beam_values():
    r = np.full(S.laser_beams, 4.0)
    r[10] = np.inf  # no return: the model's range
    r[20] = np.nan  # no information: the nearest informed beam's range
    r[30] = -np.inf
    r[40] = 0.01  # under range_min
    r[50] = 9.5  # over range_max
    r[49] = np.nan
    r[51] = 2.0
    out = robot_io.scan_to_model(scan(r, float(ANGLES[0]), float(ANGLES[-1]), rmin=0.1,
                                      rmax=9.0), ANGLES, 8.0)
    assert out.ranges[10] == 8.0
    assert out.ranges[20] == out.ranges[30] == out.ranges[40] == 4.0
    assert out.ranges[50] == 2.0  # its nearest informed beam is 51
    assert out.informed == S.laser_beams - 5 and out.nearest == pytest.approx(2.0)
    with pytest.raises(MessageError, match="scan-empty"):
        robot_io.scan_to_model(scan(np.full(10, np.nan), -1.0, 1.0), ANGLES, 8.0)


def test_narrow_scan_fills_outside_its_view():
    r = np.full(61, 2.0)
    out = robot_io.scan_to_model(scan(r, -0.5, 0.5), ANGLES, 8.0)
    assert np.all(out.ranges == 2.0) and 0 < out.informed < S.laser_beams


@pytest.mark.parametrize("bad, reason", [
    (dict(ranges=np.ones(100), a0=-1.0, a1=1.0, inc=2.0 / 180), "ranges"),
    (dict(ranges=np.ones(181), a0=-1.0, a1=1.0, inc=0.0), "angle_increment"),
    (dict(ranges=np.ones(181), a0=-1.0, a1=1.0, inc=float("nan")), "angle_increment"),
    (dict(ranges=np.ones(181), a0=-1.0, a1=1.0, inc=-2.0 / 180), "angle_increment"),
])
def test_bad_scans_refused(bad, reason):
    with pytest.raises(MessageError) as err:
        robot_io.scan_to_model(scan(bad["ranges"], bad["a0"], bad["a1"], bad["inc"]),
                               ANGLES, 8.0)
    assert err.value.reason == reason


def test_not_cdr_refused():
    for data in (b"", b"{\"x\": 1}", b"\x00\x01\x00\x00\x01"):
        with pytest.raises(MessageError, match="cdr"):
            robot_io.decode(data, msgs.LASER_SCAN)


def test_odometry_and_its_jumps():
    data = msgs.odometry(0, (1.0, 2.0, 0.5), (0.5, 0.0), 7)
    stamp, pose = robot_io.odom_pose(robot_io.decode(data, msgs.ODOMETRY))
    assert stamp == 7 and pose == pytest.approx((1.0, 2.0, 0.5))
    robot_io.check_jump((1.0, 2.0, 0.0), (1.3, 2.0, 0.0))
    with pytest.raises(MessageError, match="odom-jump"):
        robot_io.check_jump((1.0, 2.0, 0.0), (101.0, 2.0, 0.0))


def test_rendezvous_round_trip():
    data = robot_io.rendezvous_tf("robot_0/base_link", [("robot_2/base_link", 3.0, -0.4),
                                                        ("robot_1/base_link", 1.5, 2.0)], 7)
    stamp, got = robot_io.neighbours_of(robot_io.decode(data, msgs.TF_MESSAGE),
                                        "robot_0/base_link", 0)
    assert stamp == 7 and [n.robot for n in got] == [1, 2]
    assert got[0].range == pytest.approx(1.5) and got[0].bearing == pytest.approx(2.0)
    assert got[1].range == pytest.approx(3.0) and got[1].bearing == pytest.approx(-0.4)
    other = robot_io.neighbours_of(robot_io.decode(data, msgs.TF_MESSAGE), "robot_5/base_link", 5)
    assert other == (None, ())
    alone = robot_io.rendezvous_tf("robot_0/base_link", [], 9)
    assert robot_io.neighbours_of(robot_io.decode(alone, msgs.TF_MESSAGE),
                                  "robot_0/base_link", 0) == (9, ())


@pytest.mark.parametrize("stamped", [False, True])
def test_twist_round_trip(stamped):
    kind, data = robot_io.twist(0.4, -0.2, stamped=stamped, stamp=1_500_000_000,
                                frame="robot_0/base_link")
    assert kind == (robot_io.TWIST_STAMPED if stamped else robot_io.TWIST)
    stamp, v, w = robot_io.read_twist(data, stamped)
    assert (v, w) == (0.4, -0.2) and stamp == (1_500_000_000 if stamped else None)
    v, w = robot_io.heading_to_twist(0.3, 0.1, 0.1, 0.5)
    assert v == 0.5 and w == pytest.approx(2.0)
