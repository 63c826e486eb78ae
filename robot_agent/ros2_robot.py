"""`swarm agent --ros2-robot NAMESPACE`: the robot's brain on a ROS 2 robot's topics.

The same `RobotBrain` as `robot_agent.agent`, fed by a `RobotLink` (scan, odometry,
rendezvous, clock over rmw_zenoh) instead of a world's `sense`, and steering `cmd_vel`
instead of answering `cmd`. Shares, map snapshots, status and events go on the run's keys
as a native agent's do, and so does each tick's sense as the agent built it, so that the
run's recorder logs what the robot saw.

Ticks: tick t is robot time t * dt from an epoch (its /clock's 0 where one is published,
else this machine's clock from 2025-01-01T00:00Z, the same epoch in every agent, so robots
whose clocks agree also agree on tick numbers; never backwards: `swarm.ros2.ticks`). A tick runs once the robot's time reaches it, on the latest scan,
odometry and rendezvous; with `lockstep` (a synchronous `--ros2-sim`) it waits for the scan
and odometry stamped with it. The run ends after `iterations` ticks of the brain, or at
tick `iterations - 1` of a /clock, whichever comes first.

Shares (docs/design.md, shares without a world): the agent keeps Algorithm 1's schedule
itself. At tick t it shares with every peer in range that the schedule says is due, and
expects the peer to do the same (a rendezvous measures both ends alike). A share stamped t
is integrated at a later tick with this robot's own observation of tick t (or the one
nearest in time), never waited for on a real robot; in `lockstep` it is integrated at t+1
and waited for while its sender lives, so that such runs repeat.

The log: each tick's sense as the agent built it and its `cmd` (the brain's heading,
before the safety limits) go on the run's keys, and an `integrate` event names the shares
it integrated and the observation it took for them, so that `swarm replay --check-agent`
runs the brain again on what it was fed (swarm.runlog.replay_ros2).

Checkpoints (`--checkpoint-dir`, `swarm.ros2.checkpoint`): every `checkpoint_every` ticks,
as a native agent's, with the agent's iteration count, tick map and share schedule; a
restarted agent resumes from its latest, keeps it as `<name>.resumed-<tick>`, and says so in
its `ros2-robot` event at its first tick. It never runs a tick at or before its
checkpoint's; the ticks its dead process ran after it are lost (not run again), and it ends
at the same iteration count as a process never killed. Its map stays good as long as the
robot's odometry frame does (a restarted robot driver starts a new one: remove the
checkpoint then).

Safety: `Limits`. A scan older than `stale_after` of robot time, refused input, or no scan
for `lost_after` wall seconds stops the robot (zero cmd_vel) and is logged; a return under
`stop_distance` stops its forward motion (it may still turn in place); cmd_vel is zero on
exit and on Ctrl-C.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import zenoh

from swarm.core.errors import MessageError
from swarm.core.integration import IntegrationSchedule
from swarm.core.keys import Keys
from swarm.core.messages import Event, Sense, Share, Status
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.ros2 import checkpoint, rmw
from swarm.ros2.robot_io import heading_to_twist
from swarm.ros2.robot_link import RobotLink
from swarm.ros2.ticks import Ticks
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import Publishers, StopFlag, open_session, put

log = logging.getLogger("swarm.agent")
HISTORY = 64  # own observations kept for shares that arrive late
MAX_PENDING = 1024


@dataclass(frozen=True)
class Limits:
    """The safety settings of an agent on a robot (`swarm agent --ros2-robot` flags)."""

    max_speed: float = 0.5  # [m/s] forward speed never above this (nor the run's `speed`)
    stop_distance: float = 0.3  # [m] a laser return nearer than this: no forward motion
    stale_after: float = 0.5  # [s] of robot time: an older scan or odometry stops the robot
    lost_after: float = 2.0  # [s] wall time without a scan: stop, and say so

    def __post_init__(self) -> None:
        for name in ("max_speed", "stop_distance", "stale_after", "lost_after"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} {getattr(self, name)}: must be >= 0")


def robot_id(namespace: str, given: int | None) -> int:
    """`--id`, else the number the namespace ends with (`/robot_3` -> 3)."""
    if given is not None:
        return given
    m = re.search(r"(\d+)$", namespace)
    if m is None:
        raise ValueError(f"--ros2-robot {namespace!r} ends with no robot number; give --id")
    return int(m.group(1))


class Ros2RobotAgent:
    """One robot's brain on its ROS 2 topics and the run's keys."""

    def __init__(self, z: zenoh.Session, namespace: str, robot: int, settings: Settings,
                 run_id: str, *, limits: Limits = Limits(), stamped: bool = False,
                 lockstep: bool = False, domain: int = 0, distro: str = rmw.DEFAULT_DISTRO,
                 stop: StopFlag | None = None, checkpoint_dir: Path | None = None):
        self.z = z
        self.namespace = rmw.check_name(namespace, "--ros2-robot")
        self.id = robot
        self.s = settings
        self.keys = Keys(run_id)
        self.limits = limits
        self.stamped, self.lockstep = stamped, lockstep
        self.domain, self.distro = domain, distro
        self.stop = stop or StopFlag()
        self.checkpoint_path = (checkpoint_dir / f"{run_id}-robot-{robot}.ckpt"
                                if checkpoint_dir else None)
        self.resumed: int | None = None  # the tick of the checkpoint it resumed from
        self.plan = IntegrationSchedule.from_settings(settings)  # whom it shares with, when
        self.dt_ns = int(round(settings.dt * 1e9))
        self.ticks = Ticks(self.dt_ns)
        self.iterations = 0  # ticks its brain has run, in this process and those before
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            self.brain, state, blob = checkpoint.read(self.checkpoint_path)
            self.resumed = self.brain.last_tick
            self.iterations, self.ticks = state.iterations, state.ticks
            self.plan.last = dict(state.shared)
            checkpoint.archive(self.checkpoint_path, blob, self.resumed)
        else:
            self.brain = RobotBrain(robot, settings)
        self.started = False  # this process has run a tick
        self.history: dict[int, Sense] = {}
        self.pending: dict[tuple[int, int], list[Share]] = {}
        self.expect: tuple[int, tuple[int, ...]] | None = None  # (stamp, peers) due next
        self.halted: str | None = None  # why the robot stands (logged once per episode)
        self.guarded = False  # a return under stop_distance holds its forward motion
        self.pubs = Publishers(z)

    # -- the run's keys ---------------------------------------------------------------------
    def event(self, kind: str, text: str, reason: str = "", t: int | None = None,
              warn: bool = False) -> None:
        t = self.brain.sense.t if t is None and self.brain.sense else (t or 0)
        log.log(logging.WARNING if warn else logging.INFO, "%s", text)
        put(self.z, self.keys.events, Event(t=t, kind=kind, robot=self.id,
                                            source=f"robot/{self.id}", reason=reason,
                                            text=text).encode())

    def _reject(self, reason: str, detail: str) -> None:
        self.brain.counters.reject(reason)
        self.event("rejected", f"robot {self.id} dropped {detail}", reason=reason, warn=True)

    def _file_share(self, key: str, payload: bytes) -> None:
        try:
            parts = self.keys.strip(key).split("/")
            share = Share.decode(payload, sender=int(parts[1]), max_bytes=self.s.max_message_bytes)
            if share.to != self.id:
                raise MessageError("wrong-recipient", f"share for robot {share.to}")
            if share.t <= self.brain.last_tick - HISTORY:
                raise MessageError("stale", f"share of tick {share.t}")
            if len(self.pending) >= MAX_PENDING:
                raise MessageError("flood", f"{MAX_PENDING} shares already wait")
            self.pending.setdefault((share.t, share.sender), []).append(share)
        except (MessageError, ValueError, IndexError) as err:
            reason = err.reason if isinstance(err, MessageError) else "key"
            self._reject(reason, f"a message on {self.keys.strip(key)}: {err}")

    # -- stopping ---------------------------------------------------------------------------
    def halt(self, link: RobotLink, reason: str, text: str) -> None:
        """Zero cmd_vel; the first time for this reason in a row, log why. In lockstep the
        zero is stamped with the last tick done, so that a simulator never takes it for the
        command of a tick the brain has not run."""
        if not self.lockstep:
            link.send(0.0, 0.0, link.now_ns())
        elif self.brain.last_tick >= 0:
            link.send(0.0, 0.0, self.ticks.stamp(self.brain.last_tick))
        if self.halted != reason:
            self.halted = reason
            self.event("robot-stop", f"robot {self.id} stops: {text}", reason=reason,
                       warn=True)

    # -- a tick -----------------------------------------------------------------------------
    def _observed(self, stamp: int) -> Sense | None:
        """This robot's observation of tick `stamp`, or the nearest one it kept."""
        if not self.history:
            return None
        # its pose, scan and neighbours, stamped as the shares are (swarm.runlog.replay_ros2)
        return msgspec.structs.replace(self.history[self._nearest(stamp)], t=stamp)

    def _nearest(self, stamp: int) -> int:
        return min(self.history, key=lambda h: (abs(h - stamp), h))

    def _incoming(self, tick: int, presence: Presence) -> tuple[list[Share], Sense | None]:
        """The shares to integrate this tick, and the observation they go with."""
        if self.lockstep and self.expect is not None:
            stamp, peers = self.expect
            deadline = time.monotonic() + min(self.s.share_timeout, self.s.tick_timeout / 2)
            box = self._box
            while not self.stop.is_set():
                missing = [j for j in peers if (stamp, j) not in self.pending
                           and presence.is_alive(Keys.robot_alive_suffix(j))]
                if not missing:
                    break
                if time.monotonic() > deadline:
                    self.event("share-timeout", f"robot {self.id}: no share from {missing} "
                               f"of tick {stamp}", t=tick, warn=True)
                    break
                item = box.get(timeout=0.05)
                if item is not None:
                    self._file_share(*item)
        stamps = sorted({t for t, _ in self.pending if t < tick})
        if not stamps:
            return [], None
        # one observation per tick: the newest stamp's shares; older ones are superseded
        # (the delta coding then asks for a full share, so nothing is lost)
        use = stamps[-1]
        for t, j in [x for x in self.pending if x[0] < use]:
            self.pending.pop((t, j))
            self._reject("superseded", f"the share from {j} of tick {t}: a newer one came")
        shares = [m for (t, j) in sorted(self.pending) if t == use for m in self.pending[(t, j)]]
        for key in [x for x in self.pending if x[0] == use]:
            self.pending.pop(key)
        observed = self._observed(use)
        with_what = ("no observation kept" if observed is None else
                     f"its observation of tick {self._nearest(use)}")
        self.event("integrate", f"robot {self.id} integrates the shares of tick {use} from "
                   f"{sorted({m.sender for m in shares})} with {with_what}", t=tick)
        return shares, observed

    def iterate(self, link: RobotLink, presence: Presence, tick: int,
                pose: tuple[float, float, float]) -> Sense:
        s, brain = self.s, self.brain
        scan = link.scan
        assert scan is not None
        if not self.started:  # this process's first tick: where its life starts in the log
            self.started = True
            self.event("ros2-robot", f"robot {self.id} drives {self.namespace} over ROS 2 "
                       f"(domain {self.domain}, cmd_vel as "
                       f"{'TwistStamped' if self.stamped else 'Twist'}), "
                       + (f"resumed from its checkpoint of tick {self.resumed} after "
                          f"{self.iterations} of {s.iterations} iterations"
                          if self.resumed is not None else "with empty maps"), t=tick)
        nbs = tuple(n for n in link.rendezvous if n.robot != self.id and n.robot < 1 << 16)
        share_to: list[int] = []
        if s.integration:
            for n in nbs:
                if n.range <= s.radius and self.plan.eligible(tick, n.robot):
                    self.plan.record(tick, n.robot)
                    share_to.append(n.robot)
        on_clock = self.ticks.clock_tick(tick)
        final = self.iterations >= s.iterations - 1 or (
            on_clock is not None and on_clock >= s.iterations - 1)
        sense = Sense(t=tick, robot=self.id, pose=pose, ranges=scan.ranges, neighbours=nbs,
                      collided=False, final=final, share_to=tuple(share_to),
                      await_from=self.expect[1] if self.expect else ())
        out = brain.on_sense(sense)
        self.pubs.put(self.keys.sense(self.id), sense.encode())
        for m in out:
            self.pubs.put(self.keys.share(self.id, m.to), m.encode())
        shares, observed = self._incoming(tick, presence)
        self.expect = (tick, tuple(share_to)) if share_to else None
        cmd = brain.decide(shares, observed=observed)
        self.pubs.put(self.keys.cmd(self.id), cmd.encode())
        v, w = 0.0, 0.0
        if not cmd.still:
            v, w = heading_to_twist(cmd.heading, pose[2], s.dt,
                                    min(s.speed, self.limits.max_speed))
        guarded = scan.nearest < self.limits.stop_distance
        if guarded:
            v = 0.0
            if not self.guarded:
                self.event("robot-guard", f"robot {self.id}: a return at {scan.nearest:.2f} m, "
                           f"under the stop distance {self.limits.stop_distance} m: no forward "
                           "motion", reason="stop-distance", t=tick, warn=True)
        self.guarded = guarded
        link.send(v, w, self.ticks.stamp(tick))
        self.halted = None
        brain.settle()
        self.history[tick] = sense
        for old in [h for h in self.history if h <= tick - HISTORY]:
            del self.history[old]
        if brain.snapshot_due(tick, final):
            self.pubs.put(self.keys.map(self.id), brain.snapshot(tick, keyframe=final).encode())
            self.pubs.put(self.keys.status(self.id), Status(
                t=tick, robot=self.id, counters=brain.counters.as_dict()).encode())
        self.iterations += 1
        if self.checkpoint_path is not None and brain.checkpoint_due(tick):
            checkpoint.write(self.checkpoint_path, brain, checkpoint.AgentState(
                self.iterations, self.ticks, dict(self.plan.last)))
        return sense

    def _inputs(self, link: RobotLink, tick: int) -> tuple[tuple[float, float, float] | None, str]:
        """The pose to run tick `tick` on, or None and why the robot must stand."""
        now = self.ticks.stamp(tick)
        bound = int(self.limits.stale_after * 1e9)
        if link.scan is None or link.odom is None:
            return None, "no scan or odometry yet"
        if now - link.scan.stamp_ns > bound:
            return None, f"the scan is {(now - link.scan.stamp_ns) / 1e9:.2f} s old"
        if now - link.odom[0] > bound:
            return None, f"the odometry is {(now - link.odom[0]) / 1e9:.2f} s old"
        return link.odom[1], ""

    def run(self) -> int:
        """Serve the robot until its last tick (0), a stop (0) or a failure (1)."""
        k = self.keys
        self._box = Mailbox(self.z, [k.shares_to(self.id)], capacity=4096)
        presence = Presence(self.z, k.prefix)
        link = RobotLink(self.z, self.namespace, self.brain.angles, self.s.laser_range,
                         robot=self.id, domain=self.domain, distro=self.distro,
                         stamped=self.stamped)
        # after its subscriptions: a simulator that waits for the token then reaches them
        token = declare_token(self.z, k.prefix, Keys.robot_alive_suffix(self.id))
        log.info("robot %d waits for %s/scan and odom", self.id, self.namespace)
        # a resumed brain never takes up a tick it has done
        next_tick: int | None = self.brain.last_tick + 1 if self.resumed is not None else None
        try:
            while not self.stop.is_set():
                for key, payload in self._box.drain():
                    self._file_share(key, payload)
                for reason, detail in link.take_notes():
                    self.brain.counters.reject(reason)
                    self.event("rejected", f"robot {self.id} dropped a message on {detail}",
                               reason=reason, warn=True)
                    self.halt(link, reason, f"it refused a message ({detail})")
                with link.cond:
                    rebased = self._rebase(link, next_tick)
                    ready = self._due(link, next_tick)
                    if ready is None:
                        link.cond.wait(0.02)
                if rebased:
                    self.event("ros2-clock", f"robot {self.id}: {rebased}",
                               t=max(self.brain.last_tick, 0))
                if ready is None:
                    if time.monotonic() - link.scan_at > self.limits.lost_after:
                        self.halt(link, "robot-lost", f"no scan on {self.namespace}/scan for "
                                  f"{self.limits.lost_after} s")
                    continue
                pose, why = self._inputs(link, ready)
                next_tick = ready + 1
                if pose is None:
                    self.halt(link, "stale", why)
                    continue
                if self.iterate(link, presence, ready, pose).final:
                    presence.wait_gone("world", 5.0)
                    return 0
            return 0
        finally:
            try:
                link.send(0.0, 0.0, link.now_ns())
                self.pubs.put(k.status(self.id), Status(
                    t=max(self.brain.last_tick, 0), robot=self.id,
                    counters=self.brain.counters.as_dict()).encode())
            finally:
                link.close()
                presence.close()
                self._box.close()
                self.pubs.close()
                token.undeclare()

    def _rebase(self, link: RobotLink, next_tick: int | None) -> str | None:
        """Count the ticks on the time the robot gives now (under `link.cond`): its /clock
        once one has come, else this machine's; decided once the robot's inputs flow, so
        that a /clock sent with them is not missed. What changed, if ticks had run."""
        if link.scan is None or link.odom is None:
            return None
        return self.ticks.adopt("wall" if link.clock_ns is None else "clock", link.now_ns(),
                                next_tick)

    def _due(self, link: RobotLink, next_tick: int | None) -> int | None:
        """The tick to run now, if any (under `link.cond`)."""
        if self.ticks.base is None:
            return None
        if self.lockstep:  # on a simulator's /clock
            if link.scan is None or link.odom is None or link.clock_ns is None:
                return None
            tick = self.ticks.tick(link.scan.stamp_ns)
            if link.odom[0] != link.scan.stamp_ns or link.rendezvous_ns != link.scan.stamp_ns \
                    or (next_tick is not None and tick < next_tick):
                return None
            return tick
        tick = self.ticks.tick(link.now_ns())
        if next_tick is not None and tick < next_tick:
            return None
        return tick


def run_ros2_agent(conf: zenoh.Config, namespace: str, robot: int, settings: Settings,
                   run_id: str, **kw) -> int:
    """Open a session and drive one ROS 2 robot (the `swarm agent --ros2-robot` command)."""
    stop = StopFlag()
    try:
        with open_session(conf) as session:
            return Ros2RobotAgent(session, namespace, robot, settings, run_id, stop=stop,
                                  **kw).run()
    finally:
        stop.restore()
