"""`swarm agent --ros2-robot` against a scripted ROS 2 robot on loopback.

A real router and a real agent process; the test is the robot: it publishes LaserScan and
Odometry on rmw_zenoh's keys with the attachment rmw_zenoh's subscribers require, and
decodes the agent's cmd_vel with rosbags. It runs on its own clock (no /clock), as a robot
without a simulator does.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from swarm.core.keys import Keys
from swarm.core.messages import Event
from swarm.ros2 import msgs, rmw
from swarm.runtime.transport.config import zenoh_config
from swarm.runtime.transport.session import open_session
from tests.ros2 import test_bridge
from tests.ros2.test_bridge import wait_for

pytestmark = pytest.mark.net

ROOT = Path(__file__).resolve().parents[2]
GID = bytes(range(16))
router = test_bridge.router  # the bridge tests' fixture: a `swarm router` for the module
FRONT = 2  # beams either side of straight ahead that a "wall ahead" covers


class Robot:
    """A scripted ROS 2 robot: scan and odom at 20 Hz from `self.scan()` and `self.pose`."""

    def __init__(self, z: zenoh.Session, ns: str, stamped: bool):
        self.z, self.ns = z, ns
        self.lock = threading.Lock()
        self.pose = (0.0, 0.0, 0.0)
        self.wall = 5.0  # [m] the range straight ahead
        self.beams, self.fov = 181, math.pi
        self.raw_scan: bytes | None = None  # when set, published instead of a scan
        self.raw_odom: bytes | None = None
        self.silent = False
        self.cmds: list[tuple[float, int | None, float, float]] = []  # (when, stamp, v, w)
        self.seq = 0
        cmd_type = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
        self.stamped, self.cmd_type = stamped, cmd_type
        self.sub = z.declare_subscriber(rmw.topic_key(0, f"{ns}/cmd_vel", cmd_type), self._on_cmd)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        assert sample.attachment is not None and len(sample.attachment.to_bytes()) == 33
        msg = msgs.typestore().deserialize_cdr(sample.payload.to_bytes(), self.cmd_type)
        tw = msg.twist if self.stamped else msg
        stamp = (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                 if self.stamped else None)
        with self.lock:
            self.cmds.append((time.monotonic(), stamp, tw.linear.x, tw.angular.z))

    def scan(self, stamp: int) -> bytes:
        n = self.beams
        full = self.fov >= 2 * math.pi - 1e-9
        a0 = 0.0 if full else -self.fov / 2
        inc = self.fov / n if full else self.fov / (n - 1)
        ang = a0 + inc * np.arange(n)
        r = np.full(n, 5.0, dtype=np.float32)
        front = np.abs(np.angle(np.exp(1j * ang))) <= FRONT * inc + 1e-9
        r[front] = self.wall
        t = msgs.typestore().types
        msg = t[msgs.LASER_SCAN](
            header=msgs._header(f"{self.ns.strip('/')}/base_link", stamp), angle_min=a0,
            angle_max=a0 + inc * (n - 1), angle_increment=inc, time_increment=0.0,
            scan_time=0.05, range_min=0.05, range_max=8.0, ranges=r,
            intensities=np.zeros(0, dtype=np.float32))
        return msgs.serialize(msg, msgs.LASER_SCAN)

    def _put(self, topic: str, msgtype: str, data: bytes) -> None:
        self.seq += 1
        self.z.put(rmw.topic_key(0, f"{self.ns}/{topic}", msgtype), data,
                   attachment=rmw.attachment(self.seq, time.time_ns(), GID))

    def _loop(self) -> None:
        while not self.stop.wait(0.05):
            with self.lock:
                if self.silent:
                    continue
                stamp = time.time_ns()
                odom = self.raw_odom or msgs.odometry(0, self.pose, (0.0, 0.0), stamp)
                scan = self.raw_scan or self.scan(stamp)
            self._put("odom", msgs.ODOMETRY, odom)
            self._put("scan", msgs.LASER_SCAN, scan)

    def since(self, t0: float) -> list[tuple[float, int | None, float, float]]:
        with self.lock:
            return [c for c in self.cmds if c[0] >= t0]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.sub.undeclare()


class Agent:
    """`swarm agent --ros2-robot /robot_0` as a process, and the run's events it puts."""

    def __init__(self, router: str, z: zenoh.Session, tmp: Path, stamped: bool, *extra: str):
        self.run_id = f"r2a-{uuid.uuid4().hex[:8]}"
        self.events: list[Event] = []
        self.lock = threading.Lock()
        self.sub = z.declare_subscriber(Keys(self.run_id).events, self._on_event)
        self.log_path = tmp / f"agent-{self.run_id}.log"
        self.log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "swarm", "agent", "--ros2-robot", "/robot_0", "--run-id",
             self.run_id, "--connect", router, "--stop-distance", "0.3", "--lost-after", "1.0",
             *(["--cmd-vel-stamped"] if stamped else []), *extra],
            cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)

    def _on_event(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.events.append(Event.decode(sample.payload.to_bytes()))

    def saw(self, kind: str, reason: str | None = None) -> bool:
        with self.lock:
            return any(e.kind == kind and (reason is None or e.reason == reason)
                       for e in self.events)

    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def close(self) -> int:
        if self.log.closed:
            return self.proc.wait()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(20)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.sub.undeclare()
            self.log.close()
        return code


@pytest.fixture(scope="module")
def session(router: str) -> Iterator[zenoh.Session]:
    with open_session(zenoh_config(mode="peer", connect=[router])) as z:
        yield z


def moving(robot: Robot, t0: float) -> bool:
    return any(v > 0.1 for _, _, v, _ in robot.since(t0))


def stopped(robot: Robot, t0: float, n: int = 3) -> bool:
    got = robot.since(t0)
    return len(got) >= n and all(v == 0.0 for _, _, v, _ in got[-n:])


def test_agent_drives_stops_and_refuses(router, session, tmp_path) -> None:
    robot = Robot(session, "/robot_0", stamped=False)
    agent = Agent(router, session, tmp_path, stamped=False)
    try:
        # a 360-beam scan over 360° drives it: it is accepted
        robot.beams, robot.fov = 360, 2 * math.pi
        t0 = time.monotonic()
        wait_for(lambda: moving(robot, t0), 60, "no forward cmd_vel on a 360-beam scan: "
                 + agent.text())
        assert not agent.saw("rejected")
        # a wall ahead, under the stop distance: forward motion stops
        t0 = time.monotonic()
        with robot.lock:
            robot.wall = 0.2
        wait_for(lambda: stopped(robot, t0), 20, "no stop before a wall at 0.2 m: " + agent.text())
        assert agent.saw("robot-guard", "stop-distance")
        with robot.lock:
            robot.wall = 5.0
        t0 = time.monotonic()
        wait_for(lambda: moving(robot, t0), 20, "it did not drive on once the wall went")
        # bad input: each dropped, counted, logged, and the robot stops rather than steers
        for what, reason in (("not-cdr", "cdr"), ("ranges", "ranges"),
                             ("increment", "angle_increment"), ("jump", "odom-jump")):
            with robot.lock:
                if what == "not-cdr":
                    robot.raw_scan = b"\x93\x01\x02\x03 not a CDR message"
                elif what == "ranges":
                    robot.raw_scan = _bad_scan(robot, n=100, inc=math.pi / 180)
                elif what == "increment":
                    robot.raw_scan = _bad_scan(robot, n=181, inc=0.0)
                else:
                    robot.raw_odom = msgs.odometry(0, (100.0, 0.0, 0.0), (0.0, 0.0),
                                                   time.time_ns())
            t0 = time.monotonic()
            wait_for(lambda r=reason: agent.saw("rejected", r), 20, f"no rejection {reason}")
            wait_for(lambda t=t0: stopped(robot, t), 20, f"no stop on {what}: " + agent.text())
            with robot.lock:
                robot.raw_scan = robot.raw_odom = None
            t0 = time.monotonic()
            wait_for(lambda t=t0: moving(robot, t), 20, f"it did not drive on after {what}")
        # a silent robot: zero cmd_vel and a log line
        t0 = time.monotonic()
        with robot.lock:
            robot.silent = True
        wait_for(lambda: robot.since(t0) and robot.since(t0)[-1][2] == 0.0, 20,
                 "no zero cmd_vel for a silent robot")
        wait_for(lambda: agent.saw("robot-stop", "robot-lost"), 20, "no robot-lost event")
        wait_for(lambda: "stops: no scan" in agent.text(), 20, "no log line: " + agent.text())
        with robot.lock:
            robot.silent = False
        t0 = time.monotonic()
        wait_for(lambda: moving(robot, t0), 20, "it did not drive on once the robot spoke")
        # Ctrl-C: its last word is a zero cmd_vel
        assert agent.close() == 0, agent.text()
        assert robot.cmds[-1][2:] == (0.0, 0.0)
    finally:
        agent.close()
        robot.close()


def _bad_scan(robot: Robot, *, n: int, inc: float) -> bytes:
    t = msgs.typestore().types
    msg = t[msgs.LASER_SCAN](
        header=msgs._header("robot_0/base_link", time.time_ns()), angle_min=-math.pi / 2,
        angle_max=math.pi / 2, angle_increment=inc, time_increment=0.0, scan_time=0.05,
        range_min=0.05, range_max=8.0, ranges=np.full(n, 3.0, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32))
    return msgs.serialize(msg, msgs.LASER_SCAN)


def test_twist_stamped_when_asked(router, session, tmp_path) -> None:
    robot = Robot(session, "/robot_0", stamped=True)
    agent = Agent(router, session, tmp_path, stamped=True)
    try:
        t0 = time.monotonic()
        wait_for(lambda: moving(robot, t0), 60, "no TwistStamped cmd_vel: " + agent.text())
        _, stamp, v, _ = next(c for c in robot.since(t0) if c[2] > 0.1)
        assert stamp is not None and abs(stamp - time.time_ns()) < 60e9
        assert v == pytest.approx(0.5)
    finally:
        assert agent.close() == 0, agent.text()
        robot.close()
