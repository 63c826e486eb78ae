"""The agent's end of one ROS 2 robot: its scan, odometry, rendezvous and clock in, cmd_vel out.

A node `NAMESPACE/swarm_agent` on rmw_zenoh subscribes to `NAMESPACE/scan`, `NAMESPACE/odom`,
`NAMESPACE/rendezvous` (tf2_msgs/TFMessage: `<ns>/base_link -> robot_j/base_link`, one
transform per peer detected) and `/clock`, with the sensor-data QoS (best effort, which
takes reliable publishers too), and publishes `NAMESPACE/cmd_vel` (Twist, or TwistStamped).
Samples are converted on Zenoh's threads (`swarm.ros2.robot_io`); the latest of each is
kept. A message refused is counted by reason and noted for the agent to log.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import zenoh

from swarm.core.errors import MessageError
from swarm.core.messages import Neighbour
from swarm.ros2 import msgs, rmw, robot_io
from swarm.ros2.node import Node

SENSOR_QOS = rmw.QoS(reliability=rmw.BEST_EFFORT, depth=5)
CMD_QOS = rmw.QoS(depth=10)
NODE_NAME = "swarm_agent"


def base_frame(namespace: str) -> str:
    """`/robot_0` -> `robot_0/base_link` (REP-105 frames prefixed by the namespace)."""
    return f"{namespace.strip('/')}/base_link" if namespace != "/" else "base_link"


def _warm_up(stamped: bool) -> None:
    """rosbags builds each type's CDR codec at its first use, which takes a noticeable
    time: build them before the robot's messages flow, not on its first scan."""
    robot_io.twist(0.0, 0.0, stamped=stamped)
    for data, msgtype in ((msgs.clock(0), msgs.CLOCK), (msgs.tf_message([], 0), msgs.TF_MESSAGE),
                          (msgs.odometry(0, (0.0, 0.0, 0.0), (0.0, 0.0), 0), msgs.ODOMETRY),
                          (msgs.laser_scan(0, np.ones(2), angle_min=0.0, angle_max=1.0,
                                           range_max=1.0, stamp_ns=0, scan_time=0.1),
                           msgs.LASER_SCAN)):
        robot_io.decode(data, msgtype)


class RobotLink:
    """The latest inputs of one robot, and its cmd_vel."""

    def __init__(self, z: zenoh.Session, namespace: str, angles: np.ndarray,
                 laser_range: float, *, robot: int, domain: int = 0,
                 distro: str = rmw.DEFAULT_DISTRO, stamped: bool = False):
        self.ns = rmw.check_name(namespace, "--ros2-robot")
        self.frame = base_frame(self.ns)
        self.robot = robot
        self.angles = angles
        self.laser_range = laser_range
        self.stamped = stamped
        self.cond = threading.Condition()
        self.scan: robot_io.Scan | None = None
        self.scan_at = time.monotonic()  # wall time of the last scan (or of the start)
        self.odom: tuple[int, tuple[float, float, float]] | None = None
        self.rendezvous: tuple[Neighbour, ...] = ()
        self.rendezvous_ns: int | None = None  # its stamp, where the detector gave one
        self.clock_ns: int | None = None
        self.rejected: dict[str, int] = {}
        self.notes: list[tuple[str, str]] = []  # (reason, detail) not yet logged
        _warm_up(stamped)
        self.node = Node(z, self.ns, NODE_NAME, domain=domain, distro=distro)
        try:
            self.cmd_pub = self.node.publisher(
                self._topic("cmd_vel"), robot_io.TWIST_STAMPED if stamped else robot_io.TWIST,
                CMD_QOS)
            self.node.subscribe(self._topic("scan"), msgs.LASER_SCAN, SENSOR_QOS, self._on_scan)
            self.node.subscribe(self._topic("odom"), msgs.ODOMETRY, SENSOR_QOS, self._on_odom)
            self.node.subscribe(self._topic("rendezvous"), msgs.TF_MESSAGE, SENSOR_QOS,
                                self._on_rendezvous)
            self.node.subscribe("/clock", msgs.CLOCK, SENSOR_QOS, self._on_clock)
        except Exception:
            self.node.close()
            raise

    def _topic(self, name: str) -> str:
        return f"/{name}" if self.ns == "/" else f"{self.ns}/{name}"

    def _refuse(self, topic: str, err: MessageError) -> None:
        with self.cond:
            self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
            if len(self.notes) < 1000:
                self.notes.append((err.reason, f"{self._topic(topic)}: {err.detail}"))

    def _on_scan(self, data: bytes, _source_ns: int) -> None:
        try:
            scan = robot_io.scan_to_model(robot_io.decode(data, msgs.LASER_SCAN), self.angles,
                                          self.laser_range)
        except MessageError as err:
            self._refuse("scan", err)
            return
        with self.cond:
            self.scan, self.scan_at = scan, time.monotonic()
            self.cond.notify_all()

    def _on_odom(self, data: bytes, _source_ns: int) -> None:
        try:
            stamp, pose = robot_io.odom_pose(robot_io.decode(data, msgs.ODOMETRY))
            robot_io.check_jump(self.odom[1] if self.odom else None, pose)
        except MessageError as err:
            self._refuse("odom", err)
            return
        with self.cond:
            self.odom = (stamp, pose)
            self.cond.notify_all()

    def _on_rendezvous(self, data: bytes, _source_ns: int) -> None:
        try:
            stamp, nbs = robot_io.neighbours_of(robot_io.decode(data, msgs.TF_MESSAGE),
                                                self.frame, self.robot)
        except MessageError as err:
            self._refuse("rendezvous", err)
            return
        with self.cond:
            self.rendezvous = nbs
            self.rendezvous_ns = stamp
            self.cond.notify_all()

    def _on_clock(self, data: bytes, _source_ns: int) -> None:
        try:
            msg: Any = robot_io.decode(data, msgs.CLOCK)
        except MessageError as err:
            self._refuse("clock", err)
            return
        with self.cond:
            self.clock_ns = int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec)
            self.cond.notify_all()

    def now_ns(self) -> int:
        """The robot's time: its /clock where one is published, else this machine's."""
        return self.clock_ns if self.clock_ns is not None else time.time_ns()

    def take_notes(self) -> list[tuple[str, str]]:
        with self.cond:
            notes, self.notes = self.notes, []
        return notes

    def send(self, v: float, w: float, stamp_ns: int) -> None:
        self.cmd_pub.put(robot_io.twist(v, w, stamped=self.stamped, stamp=stamp_ns,
                                        frame=self.frame)[1])

    def close(self) -> None:
        self.node.close()
