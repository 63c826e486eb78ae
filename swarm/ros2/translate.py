"""A run's wire messages as ROS 2 topics: what the bridge publishes and a rosbag2 holds.

Per robot k, under `<prefix>/robot_k`: `scan` (LaserScan, as sensed), `odom` (Odometry,
its own pose estimate), `map` (OccupancyGrid of its occupancy, transient local, at each map
snapshot) and `pheromone` (OccupancyGrid of τ as 0..100). For the run: `<prefix>/clock`
(simulated time, at each new tick), `<prefix>/tf` (`robot_k/odom -> robot_k/base_link` at
each sense) and `<prefix>/tf_static` (`robot_k/map -> robot_k/odom`, the identity, and with
`truth` the true start `world -> robot_k/map`), transient local, one message holding every
static transform as `static_transform_publisher` keeps it.

`Translator` is pure: wire messages in, CDR messages out; it keeps each robot's map canvas
(its snapshots' tiles) and last pose. Malformed messages are dropped and counted by reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core.errors import MessageError
from swarm.core.geometry import wrap_angle
from swarm.core.maps import beam_angles
from swarm.core.messages import MapSnapshot, RunInfo, Sense, Truth
from swarm.core.settings import Settings
from swarm.core.snapshot import TileCanvas, decode_tile_blocks
from swarm.core.tiles import LAYER_DTYPES
from swarm.ros2 import msgs
from swarm.ros2.rmw import TRANSIENT_LOCAL, QoS, check_name

ROBOT_NODE = "agent"  # robot k's node: /robot_k/agent
RUN_NODE = "swarm_bridge"  # the clock's and the transforms' node
LATCHED = QoS(durability=TRANSIENT_LOCAL, depth=1)  # a map or tf_static: the last one counts
STREAM = QoS(depth=10)
TF_QOS = QoS(depth=100)  # tf2's broadcaster depth


@dataclass(frozen=True)
class Topic:
    """One ROS 2 topic the run is published on, and the node that owns it."""

    name: str
    msgtype: str
    qos: QoS
    node_namespace: str
    node_name: str


@dataclass(frozen=True)
class Out:
    """One ROS 2 message to publish (or store): topic, CDR bytes, simulated time [ns]."""

    topic: str
    msgtype: str
    data: bytes
    stamp_ns: int


def run_namespace(prefix: str) -> str:
    """`--ros2-namespace`: '' or '/' (none) or a ROS 2 namespace like `/run_a`."""
    if prefix in ("", "/"):
        return "/"
    return check_name(prefix, "--ros2-namespace")


def _join(namespace: str, name: str) -> str:
    return f"/{name}" if namespace == "/" else f"{namespace}/{name}"


def robot_namespace(prefix: str, k: int) -> str:
    return _join(run_namespace(prefix), f"robot_{k}")


def run_topics(robots: int, prefix: str = "") -> list[Topic]:
    """Every topic of a run of `robots` robots: the run's own, then each robot's."""
    ns = run_namespace(prefix)
    out = [Topic(_join(ns, name), msgtype, qos, ns, RUN_NODE)
           for name, msgtype, qos in (("clock", msgs.CLOCK, STREAM), ("tf", msgs.TF_MESSAGE, TF_QOS),
                                      ("tf_static", msgs.TF_MESSAGE, LATCHED))]
    for k in range(robots):
        rns = robot_namespace(prefix, k)
        out += [Topic(_join(rns, name), msgtype, qos, rns, ROBOT_NODE)
                for name, msgtype, qos in (("scan", msgs.LASER_SCAN, STREAM),
                                           ("odom", msgs.ODOMETRY, STREAM),
                                           ("map", msgs.OCCUPANCY_GRID, LATCHED),
                                           ("pheromone", msgs.OCCUPANCY_GRID, LATCHED))]
    return out


def occupancy_percent(logodds: np.ndarray) -> np.ndarray:
    """Log-odds -> int8 percent, -1 unknown: the recorder's Foxglove grids' conversion."""
    from swarm.runlog.views import occupancy_percent as convert

    return convert(logodds)


class _Grids:
    """One robot's occupancy (as int8 percent) and pheromone canvases."""

    def __init__(self, s: Settings):
        self.occupancy = TileCanvas(s.tile_cells, s.cell_size, np.int8, -1)
        self.pheromone = TileCanvas(s.tile_cells, s.cell_size, LAYER_DTYPES["pheromone"],
                                    np.nan, 1.0 - s.rho)

    def clear(self) -> None:
        self.occupancy.clear()
        self.pheromone.clear()


class Translator:
    """Wire messages (keys without the run prefix) -> ROS 2 messages."""

    def __init__(self, *, truth: bool = False, prefix: str = ""):
        self.truth = truth
        self.ns = run_namespace(prefix)
        self.settings: Settings | None = None
        self.run_id: str | None = None
        self.rejected: dict[str, int] = {}
        self.clock_t = -1
        self._scan: tuple[float, float] = (0.0, 0.0)
        self._poses: dict[int, tuple[int, float, float, float]] = {}
        self._grids: dict[int, _Grids] = {}
        self._static: dict[tuple[str, str], msgs.Transform2D] = {}

    def topic(self, name: str, k: int | None = None) -> str:
        return _join(self.ns if k is None else robot_namespace(self.ns, k), name)

    def _reject(self, reason: str) -> list[Out]:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return []

    def stamp(self, t: int) -> int:
        dt = self.settings.dt if self.settings is not None else 0.1
        return int(round(t * dt * 1e9))

    def set_info(self, info: RunInfo) -> bool:
        """Take the run's settings (the first info only); False when they do not parse."""
        if self.settings is not None:
            return True
        try:
            self.settings = Settings.from_dict(info.settings)
        except ValueError:
            self._reject("settings")
            return False
        self.run_id = info.run_id
        ang = beam_angles(self.settings)
        self._scan = (float(ang[0]), float(ang[-1]))
        return True

    def topics(self) -> list[Topic]:
        return run_topics(self.settings.robots if self.settings else 0, self.ns)

    def handle(self, stripped: str, payload: bytes) -> list[Out]:
        """The ROS 2 messages one wire message gives (none for most)."""
        parts = stripped.split("/")
        try:
            if stripped == "world/info":
                self.set_info(RunInfo.decode(payload))
                return []
            if self.settings is None:
                return self._reject("before-info") if parts[0] in ("robot", "world") else []
            if len(parts) == 3 and parts[0] == "robot" and parts[1].isdigit():
                k = int(parts[1])
                if k >= self.settings.robots:
                    return self._reject("robot-id")
                if parts[2] == "sense":
                    return self._sense(k, payload)
                if parts[2] == "map":
                    return self._map(MapSnapshot.decode(payload, sender=k))
            elif stripped == "world/truth" and self.truth:
                return self._truth(Truth.decode(payload))
        except MessageError as err:
            return self._reject(err.reason)
        return []

    def _static_out(self, stamp_ns: int) -> Out:
        return Out(self.topic("tf_static"), msgs.TF_MESSAGE,
                   msgs.tf_message(self._static.values(), stamp_ns), stamp_ns)

    def _sense(self, k: int, payload: bytes) -> list[Out]:
        s = self.settings
        assert s is not None
        t, robot, pose, ranges = Sense.decode_scan(payload)
        if robot != k:
            return self._reject("sender")
        ns = self.stamp(t)
        out = []
        if t > self.clock_t:
            self.clock_t = t
            out.append(Out(self.topic("clock"), msgs.CLOCK, msgs.clock(ns), ns))
        map_f, odom_f, base_f = msgs.frames(k)
        if (map_f, odom_f) not in self._static:
            self._static[(map_f, odom_f)] = (map_f, odom_f, 0.0, 0.0, 0.0)
            out.append(self._static_out(ns))
        out.append(Out(self.topic("scan", k), msgs.LASER_SCAN, msgs.laser_scan(
            k, ranges, angle_min=self._scan[0], angle_max=self._scan[1],
            range_max=s.laser_range, stamp_ns=ns, scan_time=s.dt), ns))
        out.append(Out(self.topic("odom", k), msgs.ODOMETRY,
                       msgs.odometry(k, pose, self._twist(k, t, pose), ns), ns))
        out.append(Out(self.topic("tf"), msgs.TF_MESSAGE,
                       msgs.tf_message([(odom_f, base_f, *pose)], ns), ns))
        self._poses[k] = (t, *pose)
        return out

    def _twist(self, k: int, t: int, pose: tuple[float, float, float]) -> tuple[float, float]:
        """Forward speed and yaw rate since robot k's previous sense (0 for its first)."""
        prev = self._poses.get(k)
        if prev is None or t <= prev[0]:
            return 0.0, 0.0
        span = (t - prev[0]) * self.settings.dt  # type: ignore[union-attr]  # set before any sense
        dx, dy = pose[0] - prev[1], pose[1] - prev[2]
        forward = dx * math.cos(prev[3]) + dy * math.sin(prev[3])
        return forward / span, wrap_angle(pose[2] - prev[3]) / span

    def _map(self, snap: MapSnapshot) -> list[Out]:
        s = self.settings
        assert s is not None
        blocks = decode_tile_blocks(snap.tiles, s.tile_cells, s.max_message_bytes)
        grids = self._grids.get(snap.robot)
        if grids is None:
            grids = self._grids[snap.robot] = _Grids(s)
        if snap.keyframe:
            grids.clear()
        if "occupancy" in blocks:
            txs, tys, vals = blocks["occupancy"]
            grids.occupancy.put(txs, tys, occupancy_percent(vals), snap.map_time)
        if "pheromone" in blocks:
            grids.pheromone.put(*blocks["pheromone"], snap.map_time)
        ns = self.stamp(snap.t)
        frame = msgs.frames(snap.robot)[0]
        out = []
        occ, corner = grids.occupancy.dense(snap.map_time)
        if occ.size:
            out.append(Out(self.topic("map", snap.robot), msgs.OCCUPANCY_GRID,
                           msgs.occupancy_grid(frame, occ, corner, s.cell_size, ns), ns))
        tau, corner = grids.pheromone.dense(snap.map_time)
        if tau.size:
            out.append(Out(self.topic("pheromone", snap.robot), msgs.OCCUPANCY_GRID,
                           msgs.occupancy_grid(frame, msgs.tau_percent(tau), corner,
                                               s.cell_size, ns), ns))
        return out

    def _truth(self, truth: Truth) -> list[Out]:
        grew = False
        for k, x, y, th in truth.starts:
            key = (msgs.WORLD_FRAME, msgs.frames(k)[0])
            if key not in self._static and 0 <= k < self.settings.robots:  # type: ignore[union-attr]  # checked by handle
                self._static[key] = (*key, x, y, th)
                grew = True
        return [self._static_out(self.stamp(truth.t))] if grew else []
