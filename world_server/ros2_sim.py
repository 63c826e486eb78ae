"""`swarm world --ros2-sim`: the world server as a ROS 2 simulator over rmw_zenoh.

Each simulated robot k is a ROS 2 robot: the node `/swarm_sim` publishes `/clock`,
`/robot_k/scan` (LaserScan in `robot_k/base_link`), `/robot_k/odom` (its odometry, as the
native sense's pose), `/robot_k/rendezvous` (TFMessage `robot_k/base_link ->
robot_j/base_link` for each peer in radio range, empty when none) and `/tf` (`robot_k/odom
-> robot_k/base_link`), and drives robot k from `/robot_k/cmd_vel` (Twist, or TwistStamped
with `stamped`): forward speed clipped to [0, speed], yaw rate integrated over dt.

Per tick, rendezvous and odometry go out before the scan and `/clock` after it, on one
session, so that a subscriber that has the scan of a tick also has its other inputs.

- `sync` (repeatable): the world steps once every alive robot's cmd_vel for the tick has
  come (TwistStamped: stamped with the tick's time; Twist: the first after its scan), a
  silent robot waited for up to `tick_timeout`, then it stands still that tick.
- free-running: the world steps every dt / `realtime` wall seconds (as fast as it can at
  0) on each robot's latest cmd_vel.

The run's keys keep what the rest of swarm-map reads: `world/info`, `world/truth`,
`world/events` and the world's liveliness token; robots are the agents' tokens.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time

import zenoh

from swarm.core.errors import MessageError
from swarm.core.geometry import wrap_angle
from swarm.core.keys import Keys
from swarm.core.messages import Cmd, Sense
from swarm.core.settings import Settings
from swarm.core.world import World
from swarm.ros2 import msgs, rmw, robot_io
from swarm.ros2.node import Node
from swarm.ros2.robot_link import CMD_QOS
from swarm.ros2.translate import STREAM, TF_QOS
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import Publishers, StopFlag, open_session, put
from world_server.server import WorldServer

log = logging.getLogger("swarm.world")
SIM_NODE = "swarm_sim"
RESEND_S = 1.0  # [s] of silence after which a robot gets its tick's inputs again


class Ros2SimServer(WorldServer):
    """The world's physics behind ROS 2 topics; `run()` as `WorldServer.run`."""

    def __init__(self, session: zenoh.Session, settings: Settings, world: World, run_id: str,
                 *, sync: bool = True, stamped: bool = False, domain: int = 0,
                 distro: str = rmw.DEFAULT_DISTRO, **kw):
        super().__init__(session, settings, world, run_id, **kw)
        self.sync, self.stamped = sync, stamped
        self.domain, self.distro = domain, distro
        self.dt_ns = int(round(settings.dt * 1e9))
        self.cond = threading.Condition()
        self.cmds: dict[int, tuple[float, float]] = {}  # latest (v, w) per robot
        self.fresh: set[int] = set()  # robots whose cmd_vel for the tick in progress came
        self.tick_ns = -1

    def _on_cmd(self, k: int):
        def handle(data: bytes, _source_ns: int) -> None:
            try:
                stamp, v, w = robot_io.read_twist(data, self.stamped)
            except MessageError as err:
                self.reject(f"{self.keys.prefix}robot/{k}/cmd_vel", err)
                return
            with self.cond:
                if self.sync and k in self.fresh:
                    return  # the tick's command is in: a later one waits for the next tick
                if self.sync and stamp is not None and stamp != self.tick_ns:
                    return
                self.cmds[k] = (v, w)
                self.fresh.add(k)
                self.cond.notify_all()
        return handle

    def _publish_tick(self, node: Node, senses: dict[int, Sense], alive: set[int]) -> None:
        s, stamp = self.settings, self.tick_ns
        a0 = float(self.sim.angles[0])
        a1 = float(self.sim.angles[-1])
        tfs = []
        for k, sense in senses.items():
            if k not in alive:
                continue
            ns = f"/robot_{k}"
            base = msgs.frames(k)[2]
            node.publishers[f"{ns}/rendezvous"].put(robot_io.rendezvous_tf(
                base, [(msgs.frames(n.robot)[2], n.range, n.bearing) for n in sense.neighbours],
                stamp))
            v, w = self.cmds.get(k, (0.0, 0.0))
            node.publishers[f"{ns}/odom"].put(msgs.odometry(k, sense.pose, (v, w), stamp))
            node.publishers[f"{ns}/scan"].put(msgs.laser_scan(
                k, sense.ranges, angle_min=a0, angle_max=a1, range_max=s.laser_range,
                stamp_ns=stamp, scan_time=s.dt))
            tfs.append((msgs.frames(k)[1], base, *sense.pose))
        node.publishers["/tf"].put(msgs.tf_message(tfs, stamp))
        node.publishers["/clock"].put(msgs.clock(stamp))

    def _collect(self, node: Node, senses: dict[int, Sense], expect: set[int],
                 presence: Presence) -> dict[int, tuple[float, float]]:
        """The (v, w) each robot drives this tick. In sync mode a robot still silent after
        `RESEND_S` gets the tick's inputs again (the same stamp: an agent that had them
        ignores the repeat), in case its subscriptions were not yet matched."""
        if not self.sync:
            with self.cond:
                return {k: self.cmds[k] for k in expect if k in self.cmds}
        deadline = time.monotonic() + self.settings.tick_timeout
        sent = time.monotonic()
        with self.cond:
            while not self.stop.is_set():
                waiting = {k for k in expect - self.fresh
                           if presence.is_alive(Keys.robot_alive_suffix(k))}
                if not waiting:
                    break
                if time.monotonic() - sent > RESEND_S:
                    self._publish_tick(node, senses, waiting)
                    sent = time.monotonic()
                if time.monotonic() > deadline:
                    for r in waiting:
                        self.clock.lost[r] = self.clock.lost.get(r, 0) + 1
                    self.event("late", f"no cmd_vel from robots {sorted(waiting)} within "
                               f"{self.settings.tick_timeout:.0f} s: they stand still")
                    break
                self.cond.wait(0.05)
            return {k: self.cmds[k] for k in expect & self.fresh}

    def _cmds(self, twists: dict[int, tuple[float, float]]) -> tuple[dict[int, Cmd],
                                                                       dict[int, float]]:
        s = self.settings
        cmds, speeds = {}, {}
        for k, (v, w) in twists.items():
            est = self.sim.robots[k].odometry.estimate
            cmds[k] = Cmd(t=self.sim.t, robot=k, heading=wrap_angle(est.theta + w * s.dt))
            speeds[k] = min(max(v, 0.0), s.speed) if math.isfinite(v) else 0.0
        return cmds, speeds

    def run(self) -> int:
        k, s = self.keys, self.settings
        token = declare_token(self.z, k.prefix, "world")
        info_q = self.z.declare_queryable(k.info, self._on_info)
        presence = Presence(self.z, k.prefix)
        pubs = Publishers(self.z)
        node = Node(self.z, "/", SIM_NODE, domain=self.domain, distro=self.distro)
        try:
            node.publisher("/clock", msgs.CLOCK, STREAM)
            node.publisher("/tf", msgs.TF_MESSAGE, TF_QOS)
            for r in range(s.robots):
                ns = f"/robot_{r}"
                for name, msgtype in (("scan", msgs.LASER_SCAN), ("odom", msgs.ODOMETRY),
                                      ("rendezvous", msgs.TF_MESSAGE)):
                    node.publisher(f"{ns}/{name}", msgtype, STREAM)
                node.subscribe(f"{ns}/cmd_vel",
                               robot_io.TWIST_STAMPED if self.stamped else robot_io.TWIST,
                               CMD_QOS, self._on_cmd(r))
            if self.wait_recorder > 0 and not presence.wait_for("recorder", self.wait_recorder):
                log.error("no recorder of run %s within %.0f s", k.run_id, self.wait_recorder)
                return 3
            put(self.z, k.info, self.run_info().encode())
            self.event("world-start", f"world '{self.world.name}' up as a ROS 2 simulator for "
                       f"{s.robots} robots, {s.iterations} iterations, "
                       + ("synchronous" if self.sync else f"free-running at {s.realtime:g}x"))
            robots = [Keys.robot_alive_suffix(r) for r in range(s.robots)]
            deadline = time.monotonic() + self.join_timeout
            while not all(presence.is_alive(r) for r in robots):
                if time.monotonic() > deadline or self.stop.is_set():
                    log.error("robots %s did not come within %.0f s; start them with `swarm "
                              "agent --ros2-robot /robot_K --run-id %s --connect ...`",
                              [r for r in robots if not presence.is_alive(r)],
                              self.join_timeout, k.run_id)
                    return 3
                time.sleep(0.01)
            with self._lock:
                self.joined = set(range(s.robots))
            self.event("start", f"all {s.robots} robots are up; clock starts at {self.sim.t}")
            t_wall = time.monotonic()
            recorder_seen = presence.is_alive("recorder")
            while self.sim.t < s.iterations and not self.stop.is_set():
                recorder_seen = self._hold_for_recorder(presence, recorder_seen)
                alive = self._alive_now(presence)
                senses = self.sim.sense_all()
                with self.cond:
                    self.tick_ns = self.sim.t * self.dt_ns
                    self.fresh = set()
                self._publish_tick(node, senses, alive)
                twists = self._collect(node, senses, set(senses) & alive, presence)
                self.last_truth = self.sim.truth().encode()
                pubs.put(k.truth, self.last_truth)
                self.sim.step(*self._cmds(twists))
                target = t_wall + self.sim.t * s.dt / s.realtime if s.realtime > 0 else 0.0
                if target > time.monotonic():
                    self.stop.wait(target - time.monotonic())
            done = self.sim.t >= s.iterations
            self.event("end" if done else "stopped", json.dumps(
                {"ticks": self.sim.t, "lost": self.clock.lost, "rejected": self.rejected,
                 "ros2_sim": "sync" if self.sync else f"realtime {s.realtime:g}"}))
            if presence.is_alive("recorder"):
                presence.wait_for(Keys.RECORDER_ENDED, 2.0)
            return 0 if done else 1
        finally:
            node.close()
            presence.close()
            pubs.close()
            info_q.undeclare()
            token.undeclare()


def serve_ros2(conf: zenoh.Config, settings: Settings, world: World, run_id: str, **kw) -> int:
    """Open a session and serve one run as a ROS 2 simulator (`swarm world --ros2-sim`).
    It keeps no checkpoint (a ROS 2 robot has no tick to resume at) and takes no fault
    plan (a fault plan's holds speak the run's own protocol to the agents)."""
    kw.pop("checkpoint", None)
    if kw.pop("fault_plan", None):
        raise ValueError("--ros2-sim takes no fault plan; kill or freeze the agents instead")
    stop = StopFlag()
    try:
        with open_session(conf) as session:
            return Ros2SimServer(session, settings, world, run_id, stop=stop, **kw).run()
    finally:
        stop.restore()
