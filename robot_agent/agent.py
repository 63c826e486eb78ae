"""The robot agent process: one `RobotBrain` wired to Zenoh. It never sees the world frame.

Per tick: take `sense`, run phase 1 (map update, the shares the plan in the sense names,
published robot to robot), wait for exactly the shares the plan says come to it
(`await_from`: a dead sender is not waited for, one at work is, `share_timeout` bounds
only a silence), run phase 2 and publish `cmd`; with no share due, phase 2 follows at once.
Map snapshots go to the log every `log_every` ticks, counters to `status`. Faults: a sense
repeated by a restarted world gets the same answers again; a sense newer than the tick in
progress (after a freeze) closes that tick unpublished; a world gone for longer than the
join timeout ends the agent with a message saying how to resume.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import zenoh

from robot_agent.heap import TRIM_ABOVE_ROBOTS, heap_trimmer, one_arena
from robot_agent.heartbeat import Heartbeat
from robot_agent.join import ask_to_join
from robot_agent.resync import ask_timeout, split_held, world_progress, world_tick
from robot_agent.share_wait import ShareWait
from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import (
    Busy,
    Cmd,
    Event,
    FaultStep,
    Message,
    Sense,
    Share,
    Status,
)
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.runtime.atomic import CheckpointFile, write_atomic
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import Publishers, StopFlag, open_session, put

log = logging.getLogger("swarm.agent")
MAX_PENDING = 1024  # shares held for a tick not yet reached (only a flood gets near it)
BUSY_EVERY = 0.05  # of tick_timeout: how often a long tick says it is still under way
# [s] a world gone this long without this agent being stopped too is lost, not interrupted
# (Ctrl-C and the launcher's stop signal the world and the agents together)
STOP_GRACE_S = 0.5
# [s] the loop's longest sleep: how late it may notice a stop signal, a lost world or a
# patience run out; each wake-up costs a thread switch in each of up to 256 agents
WAIT_S = 0.5


class Agent:
    """One robot's process wiring."""

    def __init__(self, session: zenoh.Session, robot: int, run_id: str, *,
                 stop: StopFlag | None = None, checkpoint_dir: Path | None = None,
                 join_timeout: float = 60.0):
        self.z = session
        self.id = robot
        self.keys = Keys(run_id)
        self.stop = stop or StopFlag()
        self.checkpoint_path = (checkpoint_dir / f"{run_id}-robot-{robot}.ckpt"
                                if checkpoint_dir else None)
        self.checkpoint_file = (CheckpointFile(self.checkpoint_path)
                                if self.checkpoint_path is not None else None)
        self.join_timeout = join_timeout
        self.brain: RobotBrain | None = None
        self.pending: dict[tuple[int, int], list[Share]] = {}  # (t, sender) -> candidates
        self.join_tick: int | None = None  # first tick the world offered when we joined
        self.rejected: dict[str, int] = {}
        self.current: Sense | None = None  # the tick in progress (phase 1 done)
        self.pubs = Publishers(session)  # cmd, shares, map, status
        self.trim_heap = heap_trimmer()
        self.early_cmd: Cmd | None = None  # its cmd, when steer_first already made it
        # what the tick in progress and the last finished tick sent, to send again after a
        # world restart: the messages, encoded again then (a broadcast's shares hold one
        # blob between them, their payloads one copy each)
        self.current_out: list[tuple[str, Message]] = []
        self.last_out: list[tuple[str, Message]] = []
        self.share_wait = ShareWait()  # the tick's wait for its announced shares
        self.share_arrived = 0.0  # when the last share came in
        self.busy_at = 0.0  # when this tick's work began or last said it was under way
        self.held: list[Sense] = []  # later senses held back (see `_on_sense`)
        self.beat = Heartbeat(session, self.keys, robot)  # its word of work, and its peers'
        self.resync_asked = 0.0  # when the world was last asked for its tick (`_jump`)
        # what a planned fault's hold waits for and answers (DESIGN section 7): the last
        # tick fully done (cmd out, snapshot put, due checkpoint on disk), the tick of the
        # checkpoint on disk and that of the last snapshot and status put
        self._done = threading.Condition()
        self.done_tick = -1
        self.ckpt_tick = -1
        self.logged_tick = -1

    # -- helpers ------------------------------------------------------------------------
    def event(self, kind: str, text: str, reason: str = "", t: int | None = None) -> None:
        if t is None:
            t = self.brain.sense.t if self.brain and self.brain.sense else 0
        put(self.z, self.keys.events, Event(t=t, kind=kind, robot=self.id,
                                            source=f"robot/{self.id}", reason=reason,
                                            text=text).encode())

    def reject(self, key: str, err: MessageError | str, detail: str = "") -> None:
        reason = err.reason if isinstance(err, MessageError) else err
        detail = err.detail if isinstance(err, MessageError) else detail
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.event("rejected", f"robot {self.id} dropped a message on "
                   f"{self.keys.strip(key)}: {detail}", reason=reason)

    def join(self) -> Settings:
        """Ask the world to take part; returns the run's settings."""
        resume = -1
        blob = None
        if self.checkpoint_path is not None and self.checkpoint_path.exists():
            blob = self.checkpoint_path.read_bytes()
            resume = RobotBrain.restore(blob).last_tick
        msg = ask_to_join(self.z, self.keys, self.id, resume, self.join_timeout, self.stop)
        settings = Settings.from_dict(msg.settings)
        if blob is not None:
            self.brain = RobotBrain.restore(blob)
            with self._done:
                self.done_tick = self.ckpt_tick = self.brain.last_tick
            # keep the checkpoint it resumed from, for the record (and the tests)
            assert self.checkpoint_path is not None
            archive = self.checkpoint_path.with_name(
                f"{self.checkpoint_path.name}.resumed-{self.brain.last_tick}")
            write_atomic(archive, blob, fsync=False)
            self.event("restart", f"robot {self.id} resumed from its checkpoint of tick "
                       f"{self.brain.last_tick} (world at tick {msg.tick}); it lost "
                       f"the sensing of {max(msg.tick - self.brain.last_tick - 1, 0)} "
                       "ticks", t=msg.tick)
        else:
            self.brain = RobotBrain(self.id, settings)
            if msg.tick > 0:
                self.event("restart", f"robot {self.id} joined at tick {msg.tick} with "
                           "no checkpoint: it starts with empty maps", t=msg.tick)
        self.join_tick = msg.tick
        return settings

    # -- the tick -------------------------------------------------------------------------
    def _file(self, key: str, payload: bytes) -> None:
        """Decode one message and put it where the tick logic looks for it."""
        brain = self.brain
        assert brain is not None
        cap = brain.settings.max_message_bytes
        parts = self.keys.strip(key).split("/")
        kind = parts[2] if len(parts) >= 3 else ""
        try:
            if kind == "sense":
                sense = Sense.decode(payload, max_bytes=cap)
                if sense.robot != self.id:
                    raise MessageError("sender", f"sense for robot {sense.robot}")
                self._on_sense(sense)
            elif kind == "share":
                share = Share.decode(payload, sender=int(parts[1]), max_bytes=cap)
                if share.to != self.id:
                    raise MessageError("wrong-recipient", f"share for robot {share.to}")
                if share.t <= brain.last_tick:
                    raise MessageError("stale", f"share of tick {share.t} after tick "
                                       f"{brain.last_tick} was done")
                if len(self.pending) >= MAX_PENDING:
                    raise MessageError("flood", f"{MAX_PENDING} shares already wait for "
                                       "their tick")
                self.pending.setdefault((share.t, share.sender), []).append(share)
                self.share_arrived = time.monotonic()
            else:
                raise MessageError("key", f"unexpected key {self.keys.strip(key)}")
        except MessageError as err:
            self.reject(key, err)

    def _publish(self, out: list[tuple[str, Message]]) -> None:
        for key, msg in out:
            self.pubs.put(key, msg.encode())

    def _start(self, sense: Sense) -> None:
        """Phase 1 of a tick: map the scan, send the shares the plan names. A tick with
        no share either way steers at once instead (`RobotBrain.steer_first`), and the
        scan is mapped after the cmd is out."""
        brain = self.brain
        assert brain is not None
        began = time.perf_counter()
        self.beat.working = (sense.t, time.monotonic())
        if sense.share_to or sense.await_from:
            self.early_cmd = None
            shares = brain.on_sense(sense)
        else:
            self.early_cmd = brain.steer_first(sense)
            shares = []
        out: list[tuple[str, Message]] = [(self.keys.share(self.id, m.to), m) for m in shares]
        self._publish(out)
        self.current = sense
        self.current_out = out
        self.share_wait.reset()
        self.progress_at = self.busy_at = time.monotonic()
        self.beat.working = None
        brain.counters.timing["work_us"] += int(1e6 * (time.perf_counter() - began))

    def _busy(self, done: int, of: int) -> None:
        """A long tick makes progress (shares come in, merges are done): tell the world it
        is under way, at most every `BUSY_EVERY` of `tick_timeout` (the world waits for a
        robot that says so)."""
        brain, sense = self.brain, self.current
        assert brain is not None and sense is not None
        now = time.monotonic()
        if now - self.busy_at < BUSY_EVERY * brain.settings.tick_timeout:
            return
        self.busy_at = now
        self.pubs.put(self.keys.busy(self.id),
                      Busy(t=sense.t, robot=self.id, done=done, of=of).encode())

    def _ready(self, presence: Presence) -> list[Share] | None:
        """The shares to integrate when the current tick can finish, else None."""
        brain = self.brain
        assert brain is not None and self.current is not None
        t = self.current.t
        want = set(self.current.await_from)
        if not want:
            return []
        patience = min(brain.settings.share_timeout, brain.settings.tick_timeout / 2)
        wait = self.share_wait
        have = [j for (tick, j) in self.pending if tick == t]

        def alive(senders: set[int]) -> set[int]:
            up = presence.alive()  # one look under the lock, not one per sender
            return {j for j in senders if Keys.robot_alive_suffix(j) in up}

        missing = wait.missing(want, have, alive)
        if missing:
            missing, gone = wait.settle(t, missing, now=time.monotonic(), patience=patience,
                                        heard_at=lambda j: self.beat.heard_at(j, t),
                                        last_share=self.share_arrived,
                                        ask=lambda: world_progress(
                                            self.z, self.keys, ask_timeout(brain.settings)))
            if gone:
                self.event("share-timeout", f"robot {self.id}: no share from {sorted(gone)} "
                           f"at tick {t}, no word from them for {patience} s, {wait.why}")
            if missing:  # the world waits for a robot that says it is waiting
                self._busy(len(want) - len(missing), len(want))
                return None
        return [m for j in sorted(want) for m in self.pending.pop((t, j), [])]

    def _finish(self, shares: list[Share], publish: bool = True) -> Sense:
        """Phase 2: integrate and steer, publish the cmd (the world steps meanwhile), then
        deposit and publish the snapshot; status, checkpoint."""
        brain = self.brain
        sense = self.current
        assert brain is not None and sense is not None
        began = time.perf_counter()
        self.busy_at = time.monotonic()
        self.beat.working = (sense.t, self.busy_at)
        cmd = (self.early_cmd if self.early_cmd is not None
               else brain.decide(shares, progress=self._busy if len(shares) > 1 else None))
        self.early_cmd = None
        out: list[tuple[str, Message]] = [(self.keys.cmd(self.id), cmd)]
        if publish:
            self._publish(out)
        brain.settle()
        if brain.snapshot_due(sense.t, sense.final):
            snap = (self.keys.map(self.id), brain.snapshot(sense.t, keyframe=sense.final))
            out.append(snap)
            if publish:
                self._publish([snap])
        brain.counters.timing["work_us"] += int(1e6 * (time.perf_counter() - began))
        logged = publish and brain.snapshot_due(sense.t, sense.final)
        if logged:
            self.pubs.put(self.keys.status(self.id), self.status().encode())
        saved = self.checkpoint_path is not None and brain.checkpoint_due(sense.t)
        if saved:
            self._save()
        # trim after the ticks that free large temporaries, and only in swarms large enough
        # for memory to be tight: elsewhere the pages given back are faulted in again on the
        # next merge, which costs CPU and saves no peak
        if (shares or self.current_out or saved) and brain.settings.robots > TRIM_ABOVE_ROBOTS:
            self.trim_heap()
        for key in [x for x in self.pending if x[0] <= sense.t]:
            for _ in self.pending.pop(key):
                self.reject(self.keys.share(key[1], self.id),
                            MessageError("unannounced", f"share from {key[1]} for tick "
                                         f"{key[0]} that the world's plan did not name"))
        self.last_out = self.current_out + out
        self.current = None
        self.beat.working = None
        self.progress_at = time.monotonic()
        with self._done:
            if saved:
                self.ckpt_tick = sense.t
            if logged:
                self.logged_tick = sense.t
            self.done_tick = sense.t
            self._done.notify_all()
        return sense

    def _on_hold(self, query: zenoh.Query) -> None:
        """`robot/<k>/hold` (zenoh's thread): the world holds its clock for a planned
        fault. `hold` t: reply once tick t is done, its checkpoint (if due) on disk, so
        that a kill lands after it; `resume` t: after a freeze, take sense t as the next
        tick at once (no `resync_after` wait). Nothing the main loop needs is waited on."""
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            msg = FaultStep.decode(payload)
            if msg.robot != self.id or msg.action not in ("hold", "resume"):
                raise MessageError("value", f"{msg.action} for robot {msg.robot}")
            patience = self.brain.settings.tick_timeout if self.brain is not None else 30.0
            if msg.action == "resume":
                self.join_tick = msg.t
                ok = True
            else:
                with self._done:
                    ok = self._done.wait_for(lambda: self.done_tick >= msg.t, patience)
            with self._done:
                done, ckpt, logged = self.done_tick, self.ckpt_tick, self.logged_tick
            query.reply(query.key_expr, FaultStep(t=done, robot=self.id, action=msg.action,
                                                  ok=ok, value=ckpt, logged=logged).encode())
        except MessageError as err:
            self.reject(str(query.key_expr), err)
            query.reply_err(f"hold refused: {err}".encode())
        except Exception as exc:  # never raise out of a callback
            log.exception("hold handler failed: %s", exc)

    def _on_sense(self, sense: Sense) -> None:
        """Start, repeat or hold a sense. Only the world sends senses, and only the next
        tick, the same tick again (after a world restart) or the tick it offered when this
        robot joined or resumed. Any later sense is held, and taken only once the world,
        asked on its queryable, says it is at that tick: at once while joining, else when
        nothing has moved for `resync_after` (so a forged one changes nothing, at any load)."""
        brain = self.brain
        assert brain is not None
        key = self.keys.sense(self.id)
        if self.current is not None:
            if sense.t == self.current.t:
                self._publish(self.current_out)  # the world restarted mid-tick
            elif sense.t < self.current.t:
                self.reject(key, MessageError("stale", f"sense of tick {sense.t} during tick "
                                              f"{self.current.t}"))
            else:
                self.held.append(sense)
            return
        if sense.t == brain.last_tick:
            self._publish(self.last_out)  # the world restarted after our cmd
        elif sense.t < brain.last_tick:
            self.reject(key, MessageError("stale", f"sense of tick {sense.t} after tick "
                                          f"{brain.last_tick}"))
        elif sense.t == brain.last_tick + 1 or sense.t == self.join_tick:
            self.join_tick = None
            self._start(sense)
        else:
            self.held.append(sense)

    def _jump(self) -> None:
        """Take a held sense of the next tick once the tick in progress is done; take the
        newest held sense once this robot has been stuck for a while."""
        brain = self.brain
        assert brain is not None
        if not self.held:
            return
        done = self.current.t if self.current is not None else brain.last_tick
        keep = [m for m in self.held if m.t > done]
        for m in self.held:
            if m.t <= done:
                self.reject(self.keys.sense(self.id), MessageError(
                    "future", f"sense of tick {m.t} arrived ahead of tick {done}"))
        self.held = keep
        nxt = next((m for m in keep if m.t == brain.last_tick + 1), None)
        if self.current is None and nxt is not None:  # it came while the last tick ran
            self.held = [m for m in keep if m is not nxt]
            self._start(nxt)
            return
        now = time.monotonic()
        joining = self.join_tick is not None  # the world moved on while this robot joined
        if not keep or (not joining and now - self.progress_at < brain.settings.resync_after) \
                or now - self.resync_asked < min(1.0, brain.settings.resync_after):
            return
        self.resync_asked = now  # skip only to the tick the world confirms
        world_t = world_tick(self.z, self.keys, ask_timeout(brain.settings))
        if world_t is None:
            return  # no answer yet: ask again
        forged, self.held, newest = split_held(keep, world_t)
        for m in forged:
            self.reject(self.keys.sense(self.id), MessageError(
                "future", f"sense of tick {m.t}; the world is at tick {world_t}"))
        if newest is None:
            return
        self.held = []
        if self.current is not None:
            self._finish([], publish=False)  # the world moved on without us
        if not joining:
            self.event("resync", f"robot {self.id} was left behind; it skips to tick {newest.t}")
        self.join_tick = None
        self._start(newest)

    def _save(self) -> None:
        """Stream a checkpoint into its file once the tick's cmd is out (the world is
        stepping meanwhile): atomic exchange with the spare, no fsync, so a killed process
        leaves the previous or this checkpoint, never half of one."""
        assert self.brain is not None and self.checkpoint_file is not None
        with self.checkpoint_file.open() as f:
            self.brain.checkpoint_into(f)

    def status(self) -> Status:
        brain = self.brain
        assert brain is not None
        t = brain.sense.t if brain.sense else 0
        return Status(t=t, robot=self.id, counters=brain.counters.as_dict())

    def run(self) -> int:
        """Serve this robot until the run's final tick (0), a stop or a lost world (1)."""
        k = self.keys
        token = declare_token(self.z, k.prefix, Keys.robot_alive_suffix(self.id))
        hold_q = self.z.declare_queryable(k.hold(self.id), self._on_hold)
        box = Mailbox(self.z, [k.sense(self.id), k.shares_to(self.id)],
                      capacity=4096)
        presence = Presence(self.z, k.prefix)
        self.current_out = []
        self.last_out = []
        self.share_wait.reset()
        self.held = []
        self.progress_at = time.monotonic()
        try:
            self.join()
            brain = self.brain
            assert brain is not None
            self.beat.start(BUSY_EVERY * brain.settings.tick_timeout, brain.settings.max_message_bytes)
            world_gone_since: float | None = None
            while not self.stop.is_set():
                waited = time.perf_counter()
                item = box.get(timeout=WAIT_S)
                if item is not None:
                    self._file(*item)
                    for extra in box.each():  # each payload let go once filed
                        self._file(*extra)
                brain.counters.timing["wait_us"] += int(1e6 * (time.perf_counter() - waited))
                self._jump()
                if self.current is not None:
                    shares = self._ready(presence)
                    if shares is not None:
                        done = self._finish(shares)
                        if done.final:
                            # stay until the world has taken every cmd and ended (its token
                            # goes), so that the last snapshot and status are on the wire
                            # before this session closes
                            presence.wait_gone("world", 5.0)
                            return 0
                if presence.is_alive("world"):
                    world_gone_since = None
                elif world_gone_since is None:
                    world_gone_since = time.monotonic()
                    if self.stop.wait(STOP_GRACE_S):
                        self.event("stopped", f"robot {self.id}: the run was interrupted; "
                                   "the world server stopped with it")
                        break
                    self.event("world-lost", f"robot {self.id}: the world server is gone; "
                               f"waiting up to {self.join_timeout:.0f} s for it to come back")
                elif time.monotonic() - world_gone_since > self.join_timeout:
                    log.error("robot %d: the world server of run %s has been gone for %.0f s; "
                              "giving up (restart it with `swarm world --run-id %s "
                              "--checkpoint-dir ...` to resume)", self.id, k.run_id,
                              self.join_timeout, k.run_id)
                    return 1
            return 1
        finally:
            self.beat.close()
            presence.close()
            box.close()
            self.pubs.close()
            hold_q.undeclare()
            token.undeclare()


def run_agent(conf: zenoh.Config, robot: int, run_id: str, *,
              checkpoint_dir: Path | None = None, join_timeout: float = 60.0) -> int:
    """Open a session and run robot `robot` until the run ends (the `swarm agent` command)."""
    one_arena()
    stop = StopFlag()
    try:
        with open_session(conf) as session:
            return Agent(session, robot, run_id, stop=stop, checkpoint_dir=checkpoint_dir,
                         join_timeout=join_timeout).run()
    finally:
        stop.restore()
