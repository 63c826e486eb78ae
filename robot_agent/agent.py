"""The robot agent process: one `RobotBrain` wired to Zenoh. It never sees the world frame.

Per tick: take `sense`, run phase 1 (map update, shares to due neighbours, published
robot to robot), tell the world which shares it sent (`sent`), take the world's `inbox`
(the shares sent to it this tick), wait for exactly those (a sender whose liveliness token
is gone is not waited for; `share_timeout` bounds the rest), run phase 2 and publish `cmd`.
Map snapshots go to the log every `log_every` ticks, counters to `status`.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import zenoh

from swarm.atomic import write_atomic
from swarm.errors import MessageError
from swarm.keys import PROTOCOL_VERSION, Keys
from swarm.messages import Event, Inbox, JoinReply, JoinRequest, Sense, Sent, Share, Status
from swarm.robot import RobotBrain
from swarm.settings import Settings
from swarm.transport import Mailbox, Presence, StopFlag, declare_token, open_session, put

log = logging.getLogger("swarm.agent")


class JoinError(RuntimeError):
    """The world refused this robot or never answered."""


class Agent:
    """One robot's process wiring."""

    def __init__(self, session: zenoh.Session, robot: int, run_id: str, *,
                 stop: StopFlag | None = None, checkpoint_dir: Path | None = None,
                 join_timeout: float = 60.0):
        self.z = session
        self.id = robot
        self.keys = Keys(run_id)
        self.stop = stop or StopFlag()
        self.checkpoint_path = (checkpoint_dir / f"robot-{robot}.ckpt") if checkpoint_dir else None
        self.join_timeout = join_timeout
        self.brain: RobotBrain | None = None
        self.pending: dict[tuple[int, int], Share] = {}  # (t, sender) -> share
        self.inboxes: dict[int, Inbox] = {}  # t -> the world's list of shares sent to us
        self.senses: list[Sense] = []
        self.rejected: dict[str, int] = {}

    # -- helpers ------------------------------------------------------------------------
    def event(self, kind: str, text: str, reason: str = "") -> None:
        t = self.brain.sense.t if self.brain and self.brain.sense else 0
        put(self.z, self.keys.events, Event(t=t, kind=kind, robot=self.id,
                                            source=f"robot/{self.id}", reason=reason,
                                            text=text).encode())

    def reject(self, key: str, err: MessageError | str, detail: str = "") -> None:
        reason = err.reason if isinstance(err, MessageError) else err
        detail = err.detail if isinstance(err, MessageError) else detail
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        if self.brain is not None:
            self.brain.counters.reject(reason)
        self.event("rejected", f"robot {self.id} dropped a message on "
                   f"{self.keys.strip(key)}: {detail}", reason=reason)

    def join(self) -> Settings:
        """Ask the world to take part; returns the run's settings."""
        resume = -1
        blob = None
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            blob = self.checkpoint_path.read_bytes()
            resume = RobotBrain.restore(blob).last_tick
        req = JoinRequest(robot=self.id, protocol=PROTOCOL_VERSION, resume_tick=resume).encode()
        deadline = time.monotonic() + self.join_timeout
        warned = False
        while not self.stop.is_set():
            for reply in self.z.get(self.keys.join, payload=req, timeout=2.0):
                if reply.ok is None:
                    raise JoinError(f"the world refused robot {self.id}: "
                                    f"{reply.err.payload.to_bytes().decode(errors='replace')}")
                msg = JoinReply.decode(reply.ok.payload.to_bytes())
                if not msg.accepted:
                    raise JoinError(f"the world refused robot {self.id}: {msg.reason}")
                settings = Settings.from_dict(msg.settings)
                if blob is not None:
                    self.brain = RobotBrain.restore(blob)
                    self.event("restart", f"robot {self.id} resumed from its checkpoint of tick "
                               f"{self.brain.last_tick}")
                else:
                    self.brain = RobotBrain(self.id, settings)
                    if msg.tick > 0:
                        self.event("restart", f"robot {self.id} joined at tick {msg.tick} with "
                                   "no checkpoint: it starts with empty maps")
                return settings
            if time.monotonic() > deadline:
                raise JoinError(f"no world server answered on {self.keys.join} within "
                                f"{self.join_timeout:.0f} s; is `swarm world --run-id "
                                f"{self.keys.run_id}` running and connected to the same router?")
            if not warned:
                log.info("robot %d: waiting for the world server of run %s", self.id,
                         self.keys.run_id)
                warned = True
            self.stop.wait(0.2)
        raise JoinError("stopped before joining")

    # -- the tick -------------------------------------------------------------------------
    def _receive(self, box: Mailbox, timeout: float) -> bool:
        """Take one message (waiting at most `timeout`) and file it; False if none came."""
        item = box.get(timeout=timeout)
        if item is None:
            return False
        key, payload = item
        brain = self.brain
        assert brain is not None
        cap = brain.s.max_message_bytes
        parts = self.keys.strip(key).split("/")
        kind = parts[2] if len(parts) >= 3 else ""
        try:
            if kind == "sense":
                sense = Sense.decode(payload, max_bytes=cap)
                if sense.robot != self.id:
                    raise MessageError("sender", f"sense for robot {sense.robot}")
                if sense.t <= brain.last_tick:
                    raise MessageError("stale", f"sense of tick {sense.t} after {brain.last_tick}")
                self.senses.append(sense)
            elif kind == "inbox":
                inbox = Inbox.decode(payload, max_bytes=cap)
                if inbox.robot != self.id:
                    raise MessageError("sender", f"inbox for robot {inbox.robot}")
                self.inboxes[inbox.t] = inbox
            elif kind == "share":
                share = Share.decode(payload, sender=int(parts[1]), max_bytes=cap)
                if share.to != self.id:
                    raise MessageError("wrong-recipient", f"share for robot {share.to}")
                self.pending[(share.t, share.sender)] = share
            else:
                raise MessageError("key", f"unexpected key {self.keys.strip(key)}")
        except MessageError as err:
            self.reject(key, err)
        return True

    def _await(self, box: Mailbox, presence: Presence, t: int) -> list[Share] | None:
        """The shares the world says were sent to this robot at tick t (None: no inbox)."""
        brain = self.brain
        assert brain is not None
        deadline = time.monotonic() + brain.s.tick_timeout + brain.s.share_timeout
        while t not in self.inboxes and not self.stop.is_set():
            if self._receive(box, 0.1):
                continue
            if not presence.is_alive("world"):
                self.event("world-lost", f"robot {self.id}: the world server is gone during "
                           f"tick {t}; waiting for it to come back")
                return None
            if time.monotonic() > deadline:
                return None
        inbox = self.inboxes.pop(t, None)
        if inbox is None:
            return None
        want = set(inbox.senders)
        deadline = time.monotonic() + brain.s.share_timeout
        while not self.stop.is_set():
            missing = {j for j in want if (t, j) not in self.pending
                       and presence.is_alive(Keys.robot_alive_suffix(j))}
            if not missing:
                break
            if time.monotonic() > deadline:
                self.event("share-timeout", f"robot {self.id}: no share from {sorted(missing)} "
                           f"within {brain.s.share_timeout} s at tick {t}")
                break
            self._receive(box, 0.05)
        got = [self.pending.pop((t, j)) for j in sorted(want) if (t, j) in self.pending]
        for (st, j) in sorted(self.pending):
            if st <= t:
                self.pending.pop((st, j))
                self.reject(self.keys.share(j, self.id),
                            MessageError("unannounced", f"share from {j} for tick {st} that "
                                         "the world did not announce"))
        for old in [x for x in self.inboxes if x <= t]:
            del self.inboxes[old]
        return got

    def status(self) -> Status:
        brain = self.brain
        assert brain is not None
        t = brain.sense.t if brain.sense else 0
        return Status(t=t, robot=self.id, counters=brain.counters.as_dict())

    def run(self) -> int:
        k = self.keys
        token = declare_token(self.z, k.prefix, Keys.robot_alive_suffix(self.id))
        box = Mailbox(self.z, [k.sense(self.id), k.inbox(self.id), k.shares_to(self.id)],
                      capacity=4096)
        presence = Presence(self.z, k.prefix)
        try:
            self.join()
            brain = self.brain
            assert brain is not None
            s = brain.s
            while not self.stop.is_set():
                waited = time.perf_counter()
                while not self.senses and not self.stop.is_set():
                    self._receive(box, 0.1)
                if not self.senses:
                    break
                sense = self.senses.pop(0)
                if sense.t <= brain.last_tick:
                    continue
                began = time.perf_counter()
                shares = brain.on_sense(sense)
                for share in shares:
                    put(self.z, k.share(self.id, share.to), share.encode())
                put(self.z, k.sent(self.id),
                    Sent(t=sense.t, robot=self.id, to=tuple(m.to for m in shares)).encode())
                mid = time.perf_counter()
                received = self._await(box, presence, sense.t)
                if received is None:
                    if self.stop.is_set():
                        break
                    continue  # the world is gone or restarting: wait for its next sense
                resumed = time.perf_counter()
                cmd = brain.on_shares(received)
                if brain.snapshot_due(sense.t, sense.final):
                    put(self.z, k.map(self.id), brain.snapshot(sense.t).encode())
                put(self.z, k.cmd(self.id), cmd.encode())
                done = time.perf_counter()
                timing = brain.counters.timing
                timing["work_us"] += int(1e6 * ((mid - began) + (done - resumed)))
                timing["wait_us"] += int(1e6 * ((began - waited) + (resumed - mid)))
                if brain.snapshot_due(sense.t, sense.final):
                    put(self.z, k.status(self.id), self.status().encode())
                if self.checkpoint_path is not None and sense.t % s.checkpoint_every == 0:
                    write_atomic(self.checkpoint_path, brain.checkpoint())
                if sense.final:
                    return 0
            return 1
        finally:
            presence.close()
            box.close()
            token.undeclare()


def run_agent(conf: zenoh.Config, robot: int, run_id: str, *,
              checkpoint_dir: Path | None = None, join_timeout: float = 60.0) -> int:
    """Open a session and run robot `robot` until the run ends (the `swarm agent` command)."""
    stop = StopFlag()
    try:
        with open_session(conf) as session:
            return Agent(session, robot, run_id, stop=stop, checkpoint_dir=checkpoint_dir,
                         join_timeout=join_timeout).run()
    finally:
        stop.restore()
