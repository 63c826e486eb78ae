"""The world server process: owns `WorldSim`, runs the lock-step clock over Zenoh.

Tick t (docs/design.md, the tick):
1. plan the tick's shares (Algorithm 1's schedule for every pair, kept here, so that no
   two robots' bookkeeping has to agree) and publish `robot/<k>/sense` to every alive
   robot, with the peers k shares to (`share_to`) and waits for (`await_from`);
2. collect `robot/<k>/cmd`; publish `world/truth`; step the physics by dt.
Agents exchange their shares directly between 1 and 2; the world does not relay them.
A robot whose liveliness token vanishes is not waited for (it halts and stays as an
obstacle); a robot silent past `tick_timeout` (no cmd, and no `busy` saying that a long
tick is under way) is skipped for that tick.

Planned agent faults (`fault_plan`) belong to the clock (DESIGN section 7): before the
sense of tick T the world holds the clock, asks the agent to confirm that tick T-1 is done
(`robot/<k>/hold`), has the launcher carry the fault out (`launcher/fault`) and registers
its effect itself (death, rejoin, freeze, thaw at T), never from when liveliness changes.
"""

from __future__ import annotations

import json
import logging
import pickle
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import (
    PROTOCOL_VERSION,
    Busy,
    Cmd,
    Event,
    FaultStep,
    JoinReply,
    JoinRequest,
    RunInfo,
)
from swarm.core.settings import Settings
from swarm.core.world import World
from swarm.runtime.atomic import SlotFile
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import Publishers, StopFlag, open_session, put, timed_out
from world_server.sim import WorldSim

log = logging.getLogger("swarm.world")
STALL_S = 0.5  # [s] a tick that takes longer is reported as a stall of the clock
RECEIPT_S = 10.0  # [s] for the recorder to confirm a planned victim's last status
END_RECEIPT_S = 2.0  # [s] the longest the world waits for the recorder to confirm its end


@dataclass
class Clock:
    """Bookkeeping the summary reports: stalls and per-robot lost ticks."""

    stalled_ticks: int = 0
    lost: dict[int, int] = field(default_factory=dict)
    # wall-clock split for `swarm bench` [us]: physics+sensing, waiting for robots
    step_us: int = 0
    wait_us: int = 0
    stalls: list[tuple[int, float]] = field(default_factory=list)  # (tick, wall s) > STALL_S
    # (tick, action, robot, wall s) the clock was held for each planned agent fault
    holds: list[tuple[int, str, int, float]] = field(default_factory=list)


class WorldServer:
    """The world server's wiring; `run()` returns when the run ends or is stopped."""

    def __init__(self, session: zenoh.Session, settings: Settings, world: World, run_id: str,
                 *, stop: StopFlag | None = None, checkpoint: Path | None = None,
                 join_timeout: float = 60.0, progress: bool = False,
                 wait_recorder: float = 0.0, fault_plan: list[dict] | None = None):
        self.z = session
        self.s = settings
        self.world = world
        self.keys = Keys(run_id)
        self.stop = stop or StopFlag()
        self.checkpoint_path = checkpoint
        self.join_timeout = join_timeout
        self.wait_recorder = wait_recorder
        self.progress = progress
        self.sim = WorldSim(settings, world)
        self.clock = Clock()
        self.joined: set[int] = set()
        self._lock = threading.Lock()
        self.rejected: dict[str, int] = {}
        self.resumed = False
        # planned agent faults, in the order they land: {action, robot, tick, order}
        self.plan = sorted(fault_plan or [], key=lambda f: (f["tick"], f["order"]))
        self.plan_done = 0  # how many of them have been carried out
        self.down: dict[int, str] = {}  # robot -> "killed"/"frozen": the plan's, not liveliness's
        self.join_seq: dict[int, int] = {}  # joins per robot (a planned restart waits for one)
        self.busy: dict[int, tuple[int, float]] = {}  # robot -> (tick, when) of its last Busy
        # the encoded truth of the last tick done: the checkpoint keeps it, and a resumed
        # world puts it again, since a put can still be in Zenoh's queue when the process
        # is killed just after the checkpoint of the next tick (receivers drop repeats)
        self.last_truth: bytes | None = None
        self._ckpt = SlotFile(checkpoint) if checkpoint is not None else None
        blob = SlotFile.read(checkpoint) if checkpoint is not None else None
        if blob is not None:
            state = pickle.loads(blob)
            self.sim.restore(state["sim"])
            self.joined = set(state["joined"])
            self.clock = state["clock"]
            self.resumed = True
            self.last_truth = state.get("truth")
            self.plan_done = state.get("plan_done", 0)
            self.down = dict(state.get("down", {}))

    # -- messages out -----------------------------------------------------------------
    def event(self, kind: str, text: str, *, robot: int = -1, reason: str = "") -> None:
        put(self.z, self.keys.events, Event(t=self.sim.t, kind=kind, robot=robot,
                                            source="world", reason=reason, text=text).encode())

    def reject(self, key: str, err: MessageError) -> None:
        self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
        robot = self.keys.robot_of(key)
        self.event("rejected", f"dropped a message on {self.keys.strip(key)}: {err.detail}",
                   robot=robot if robot is not None else -1, reason=err.reason)

    # -- queryables (zenoh callback threads) -------------------------------------------
    def _on_join(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            req = JoinRequest.decode(payload)
            if req.protocol != PROTOCOL_VERSION:
                raise MessageError("version", f"agent speaks protocol {req.protocol}")
            if req.robot >= self.s.robots:
                reply = JoinReply(accepted=False, reason=f"this run has robots 0..{self.s.robots - 1}",
                                  settings={}, tick=self.sim.t)
            else:
                with self._lock:
                    rejoin = req.robot in self.joined
                    self.joined.add(req.robot)
                    self.join_seq[req.robot] = self.join_seq.get(req.robot, 0) + 1
                reply = JoinReply(accepted=True, reason="rejoin" if rejoin else "",
                                  settings=self.s.to_dict(), tick=self.sim.t)
            query.reply(query.key_expr, reply.encode())
        except MessageError as err:
            self.reject(str(query.key_expr), err)
            query.reply_err(f"join refused: {err}".encode())
        except Exception as exc:  # never raise out of a callback
            log.exception("join handler failed: %s", exc)

    def run_info(self) -> RunInfo:
        return RunInfo(run_id=self.keys.run_id, settings=self.s.to_dict(),
                       world=self.world.source, tick=self.sim.t)

    def _on_info(self, query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, self.run_info().encode())
        except Exception as exc:  # never raise out of a callback
            log.exception("info handler failed: %s", exc)

    # -- the clock ----------------------------------------------------------------------
    def _alive_now(self, presence: Presence) -> set[int]:
        """Robots that joined and whose liveliness token is present; deaths are logged."""
        with self._lock:
            joined = set(self.joined)
        alive = {k for k in joined if k not in self.down
                 and presence.is_alive(Keys.robot_alive_suffix(k))}
        for k in range(self.s.robots):
            if k in self.down:  # a planned fault's: its state changes with the plan only
                continue
            was = self.sim.robots[k].alive
            now = k in alive
            if was and not now:
                self.sim.set_alive(k, False)
                self.event("death", f"robot {k} is gone (liveliness lost); it halts in place",
                           robot=k)
            elif now and not was:
                self.sim.set_alive(k, True)
                self.event("rejoin", f"robot {k} is back", robot=k)
        return alive

    def _on_busy(self, sample: zenoh.Sample) -> None:
        """`robot/<k>/busy` (zenoh's thread): robot k is still working on a tick."""
        key = str(sample.key_expr)
        try:
            k = self.keys.robot_of(key)
            if k is None:
                raise MessageError("key", "not a robot key")
            msg = Busy.decode(sample.payload.to_bytes(), sender=k,
                              max_bytes=self.s.max_message_bytes)
            self.busy[k] = (msg.t, time.monotonic())
        except MessageError as err:
            self.reject(key, err)
        except Exception as exc:  # never raise out of a callback
            log.exception("busy handler failed: %s", exc)

    def _deadline(self, k: int, t: int, start: float) -> float:
        """When robot k counts as late for tick t: `tick_timeout` after the tick began or
        after the robot last said it was still working on t, whichever is later."""
        bt, at = self.busy.get(k, (-1, 0.0))
        return (max(start, at) if bt == t else start) + self.s.tick_timeout

    def _collect(self, box: Mailbox, kind: type[Cmd], t: int, expect: set[int],
                 presence: Presence) -> dict[int, Cmd]:
        """Messages of `kind` for tick t from every robot of `expect` that stays alive and
        is not silent for longer than `tick_timeout` (a `Busy` ends a silence)."""
        got: dict[int, Cmd] = {}
        start = time.monotonic()
        waiting = set(expect)
        late: set[int] = set()
        while waiting and not self.stop.is_set():
            item = box.get(timeout=0.05)
            if item is None:
                waiting = {k for k in waiting
                           if presence.is_alive(Keys.robot_alive_suffix(k))}
                now = time.monotonic()
                late |= {k for k in waiting if now > self._deadline(k, t, start)}
                waiting -= late
                continue
            key, payload = item
            k = self.keys.robot_of(key)
            try:
                if k is None:
                    raise MessageError("key", "not a robot key")
                msg = kind.decode(payload, sender=k, max_bytes=self.s.max_message_bytes)
                if msg.t != t:
                    raise MessageError("stale" if msg.t < t else "future",
                                       f"{kind.TYPE} for tick {msg.t} during tick {t}")
                if k not in expect:
                    raise MessageError("unexpected", f"robot {k} is not in this tick")
            except MessageError as err:
                self.reject(key, err)
                continue
            got[k] = msg
            waiting.discard(k)
            late.discard(k)
        for r in sorted(late):
            self.clock.lost[r] = self.clock.lost.get(r, 0) + 1
            self.event("late", f"robot {r} sent no {kind.TYPE} for tick {t} and no word of "
                       f"progress for {self.s.tick_timeout} s; it stands still this tick",
                       robot=r)
        if late:
            self.clock.stalled_ticks += 1
        return got

    def _hold_for_recorder(self, presence: Presence, seen: bool) -> bool:
        """If the run's recorder is gone, hold the clock (up to `tick_timeout`) so that
        the restarted recorder logs the ticks instead of a gap."""
        if presence.is_alive("recorder"):
            return True
        if not seen:
            return False  # a run without a recorder
        self.event("recorder-lost", f"the recorder is gone at tick {self.sim.t}; the clock "
                   f"waits up to {self.s.tick_timeout:.0f} s for it")
        if presence.wait_for("recorder", self.s.tick_timeout):
            self.event("recorder-back", f"the recorder is back at tick {self.sim.t}")
            return True
        self.event("recorder-lost", f"no recorder after {self.s.tick_timeout:.0f} s; the run "
                   "goes on unlogged")
        return False

    # -- planned faults, bound to the clock -----------------------------------------------
    def _ask(self, key: str, step: FaultStep, timeout: float) -> FaultStep | None:
        """One query of a fault step; the reply, or None (no answer within `timeout`)."""
        deadline = time.monotonic() + timeout
        while not self.stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            for reply in self.z.get(key, payload=step.encode(), timeout=min(left, 5.0)):
                if timed_out(reply):  # no answer yet: again, until the deadline
                    continue
                if reply.ok is None:
                    why = reply.err.payload.to_bytes() if reply.err is not None else b""
                    log.warning("fault step %s refused: %s", step.action,
                                why.decode(errors="replace"))
                    return None
                try:
                    return FaultStep.decode(reply.ok.payload.to_bytes())
                except MessageError as err:
                    self.reject(key, err)
                    return None
            self.stop.wait(0.05)  # nobody serves the key yet (a process starting): again
        return None

    def _hold_agent(self, k: int) -> FaultStep | None:
        """Wait for agent k to be done with tick t-1 (cmd, snapshot, due checkpoint)."""
        t = self.sim.t
        reply = self._ask(self.keys.hold(k), FaultStep(t=t - 1, robot=k, action="hold"),
                          self.s.tick_timeout)
        return reply if reply is not None and reply.ok else None

    def _await_receipt(self, k: int, logged: int, presence: Presence) -> None:
        """Wait (bounded) until the recorder has agent k's status of tick `logged`, so that
        the kill loses nothing the agent put before it: its last snapshot and status may
        travel by another route than its reply to the hold."""
        if logged < 0 or not presence.is_alive("recorder"):
            return
        deadline = time.monotonic() + RECEIPT_S
        step = FaultStep(t=logged, robot=k, action="receipt")
        while not self.stop.is_set() and time.monotonic() < deadline:
            reply = self._ask(self.keys.recorder_receipt, step, deadline - time.monotonic())
            if reply is None:
                break
            if reply.ok:
                return
            self.stop.wait(0.005)
        log.warning("the recorder did not confirm robot %d's status of tick %d within %.0f s; "
                    "the log may lack it", k, logged, RECEIPT_S)

    def _launcher_do(self, action: str, k: int) -> bool:
        reply = self._ask(self.keys.launcher_fault,
                          FaultStep(t=self.sim.t, robot=k, action=action), self.s.tick_timeout)
        if reply is None or not reply.ok:
            self.event("fault-failed", f"the launcher did not {action} robot {k} at tick "
                       f"{self.sim.t}: {reply.detail if reply else 'no answer'}", robot=k,
                       reason=action)
            return False
        return True

    def _take_down(self, k: int, action: str, presence: Presence) -> None:
        """Hold agent k at the end of tick t-1, then have its process killed; its token's
        going is awaited (bounded), so a later restart's token is never confused with it."""
        held = self._hold_agent(k) if self.sim.robots[k].alive else None
        if held is not None:
            self._await_receipt(k, held.logged, presence)
        ckpt = f"; its checkpoint of tick {held.value} is on disk" if held and held.value >= 0 \
            else ""
        if not self._launcher_do("kill", k):
            return
        presence.wait_gone(Keys.robot_alive_suffix(k), self.s.tick_timeout)
        self.down[k] = "killed"
        was = self.sim.robots[k].alive
        self.sim.set_alive(k, False)
        if was:
            self.event("death", f"robot {k} killed as planned ({action}) before its sense of "
                       f"tick {self.sim.t}{ckpt}", robot=k, reason="planned")

    def _apply_fault(self, f: dict, presence: Presence) -> int | None:
        """Carry out one planned fault; for a restart, the robot's join count before it
        (its join is awaited by `_await_joins`), else None."""
        k, action, t = int(f["robot"]), f["action"], self.sim.t
        suffix = Keys.robot_alive_suffix(k)
        self.event("fault", f"planned {action} of robot {k} at tick {t}", robot=k,
                   reason=action)
        if action == "kill":
            self._take_down(k, action, presence)
        elif action == "restart":
            if self.down.get(k) != "killed":
                self._take_down(k, action, presence)
            with self._lock:
                seq = self.join_seq.get(k, 0)
            if self._launcher_do("restart", k):
                return seq
            self.down.pop(k, None)  # unplanned from now on: it rejoins when it shows
        elif action == "freeze":
            if not self.sim.robots[k].alive or k in self.down:
                return None
            self._hold_agent(k)
            if self._launcher_do("freeze", k):
                self.down[k] = "frozen"
                self.sim.set_alive(k, False)
                self.event("freeze", f"robot {k} frozen as planned from tick {t}: silent to "
                           "the clock", robot=k, reason="planned")
        elif action == "thaw":
            if self.down.get(k) != "frozen":
                return None
            ok = self._launcher_do("thaw", k)
            reply = self._ask(self.keys.hold(k), FaultStep(t=t, robot=k, action="resume"),
                              self.s.tick_timeout) if ok else None
            ok = reply is not None and reply.ok and \
                presence.wait_for(suffix, self.s.tick_timeout)
            self.down.pop(k, None)
            if ok:
                self.sim.set_alive(k, True)
                self.event("thaw", f"robot {k} thawed as planned: answers again from tick {t}",
                           robot=k, reason="planned")
            else:
                self.event("thaw-failed", f"robot {k} did not answer within "
                           f"{self.s.tick_timeout:.0f} s of its planned thaw at tick {t}",
                           robot=k, reason="planned-timeout")
        return None

    def _await_joins(self, pending: dict[int, tuple[int, float]], presence: Presence) -> None:
        """The restarted robots of `pending` (robot -> (join count before, when the fault
        began)) join together: each is back once it has joined again and its token shows,
        or reported failed after `tick_timeout`."""
        t = self.sim.t
        deadline = time.monotonic() + self.s.tick_timeout
        waiting = set(pending)
        while waiting and not self.stop.is_set() and time.monotonic() < deadline:
            with self._lock:
                joined = {k for k in waiting if self.join_seq.get(k, 0) > pending[k][0]}
            waiting -= {k for k in joined if presence.is_alive(Keys.robot_alive_suffix(k))}
            if waiting:
                time.sleep(0.005)
        for k in sorted(pending):
            self.down.pop(k, None)
            if k in waiting:
                log.warning("robot %d's planned restart at tick %d did not join within %.1f s",
                            k, t, self.s.tick_timeout)
                self.event("restart-failed", f"robot {k}'s planned restart at tick {t} did "
                           f"not join within {self.s.tick_timeout:.0f} s; it is treated as an "
                           "unplanned fault from now on and rejoins whenever it shows",
                           robot=k, reason="planned-timeout")
            else:
                self.sim.set_alive(k, True)
                self.event("rejoin", f"robot {k} restarted as planned and back at tick {t}",
                           robot=k, reason="planned")
            self.clock.holds.append((t, "restart", k, round(time.monotonic() - pending[k][1],
                                                            3)))
        pending.clear()

    def apply_planned_faults(self, presence: Presence) -> None:
        """The planned faults due at this tick, in plan order, before its senses go out.
        The restarts of one tick are all under way before their joins are awaited."""
        pending: dict[int, tuple[int, float]] = {}
        while (self.plan_done < len(self.plan) and not self.stop.is_set()
               and self.plan[self.plan_done]["tick"] <= self.sim.t):
            f = self.plan[self.plan_done]
            k = int(f["robot"])
            if k in pending:  # a second fault on a robot coming back: once it is back
                self._await_joins(pending, presence)
            began = time.monotonic()
            seq = self._apply_fault(f, presence)
            if seq is not None:
                pending[k] = (seq, began)
            else:
                self.clock.holds.append((self.sim.t, f["action"], k,
                                         round(time.monotonic() - began, 3)))
            self.plan_done += 1
        if pending:
            self._await_joins(pending, presence)

    def save_checkpoint(self) -> None:
        """Every tick, before the next sense goes out (a few kB, written in place into a
        two-slot file): a restarted world resumes at this tick or, if it died in the middle
        of this write, at the one before, which every agent can still answer."""
        with self._lock:
            joined = sorted(self.joined)
        assert self._ckpt is not None
        self._ckpt.write(pickle.dumps(
            {"sim": self.sim.checkpoint(), "joined": joined, "clock": self.clock,
             "truth": self.last_truth, "plan_done": self.plan_done, "down": self.down},
            protocol=pickle.HIGHEST_PROTOCOL))

    def wait_for_robots(self, presence: Presence) -> bool:
        if self.resumed:  # robots keep running while the world is away: no new joins needed
            # their tokens come with the liveliness history, robot by robot: wait for every
            # one that had joined (a robot taken for dead here is logged as a death)
            with self._lock:
                had = sorted(self.joined)
            deadline = time.monotonic() + 2.0
            for r in had:
                presence.wait_for(Keys.robot_alive_suffix(r), max(0.0, deadline - time.monotonic()))
            return True
        deadline = time.monotonic() + self.join_timeout
        while not self.stop.is_set():
            with self._lock:
                joined = set(self.joined)
            if all(presence.is_alive(Keys.robot_alive_suffix(k)) for k in range(self.s.robots)) \
                    and len(joined) == self.s.robots:
                return True
            if time.monotonic() > deadline:
                missing = sorted(set(range(self.s.robots)) - joined)
                log.error("robots %s did not join within %.0f s; start them with "
                          "`swarm agent --id K --run-id %s --connect ...`", missing,
                          self.join_timeout, self.keys.run_id)
                return False
            time.sleep(0.01)
        return False

    def run(self) -> int:
        """Serve the run; 0 when every tick completed."""
        k = self.keys
        s = self.s
        token = declare_token(self.z, k.prefix, "world")
        join_q = self.z.declare_queryable(k.join, self._on_join)
        info_q = self.z.declare_queryable(k.info, self._on_info)
        cmd_box = Mailbox(self.z, k.all_cmds, capacity=4096)
        busy_sub = self.z.declare_subscriber(k.all_busy, self._on_busy)
        presence = Presence(self.z, k.prefix)
        pubs = Publishers(self.z)  # sense and truth, every tick
        try:
            # robots join (on the queryable's thread) while this waits: the recorder
            # subscribes before its token shows, so from then on it hears everything
            if self.wait_recorder > 0 and not self.resumed and \
                    not presence.wait_for("recorder", self.wait_recorder):
                log.error("no recorder of run %s within %.0f s; start `swarm record --run-id "
                          "%s ...` or leave out --wait-recorder", k.run_id, self.wait_recorder,
                          k.run_id)
                return 3
            # also put, not only served: the recorder, which subscribes to everything, then
            # has the settings before the first tick even if it never gets to ask (a short
            # run on a busy machine can end before the recorder's first query)
            put(self.z, k.info, self.run_info().encode())
            self.event("world-start", f"world '{self.world.name}' up for {s.robots} robots, "
                       f"{s.iterations} iterations" + (f", resumed at tick {self.sim.t}"
                                                       if self.resumed else ""))
            if self.plan and not presence.wait_for(Keys.LAUNCHER, self.join_timeout):
                log.error("a fault plan, but no launcher serves %s within %.0f s",
                          k.launcher_fault, self.join_timeout)
                return 3
            if not self.wait_for_robots(presence):
                return 3
            self.event("resume" if self.resumed else "start",
                       f"world resumed from its checkpoint at tick {self.sim.t}" if self.resumed
                       else f"all {s.robots} robots joined; clock starts at {self.sim.t}")
            if self.resumed and self.last_truth is not None:
                pubs.put(k.truth, self.last_truth)  # in case the killed world's was lost
            t_wall = time.monotonic()
            recorder_seen = presence.is_alive("recorder")
            while self.sim.t < s.iterations and not self.stop.is_set():
                t = self.sim.t
                recorder_seen = self._hold_for_recorder(presence, recorder_seen)
                self.apply_planned_faults(presence)
                alive = self._alive_now(presence)
                c0 = time.perf_counter()
                senses = self.sim.sense_all()
                for r, sense in senses.items():
                    if r in alive:
                        pubs.put(k.sense(r), sense.encode())
                c1 = time.perf_counter()
                cmds = self._collect(cmd_box, Cmd, t, set(senses) & alive, presence)
                c2 = time.perf_counter()
                self.last_truth = self.sim.truth().encode()
                pubs.put(k.truth, self.last_truth)
                self.sim.step(cmds)
                c3 = time.perf_counter()
                self.clock.step_us += int(1e6 * ((c1 - c0) + (c3 - c2)))
                self.clock.wait_us += int(1e6 * (c2 - c1))
                if c3 - c0 > STALL_S:  # a fault (or a very slow robot) held the clock
                    self.clock.stalls.append((t, round(c3 - c0, 3)))
                if self.checkpoint_path is not None:
                    self.save_checkpoint()
                if s.realtime > 0:
                    target = t_wall + self.sim.t * s.dt / s.realtime
                    delay = target - time.monotonic()
                    if delay > 0:
                        self.stop.wait(delay)
            done = self.sim.t >= s.iterations
            self.event("end" if done else "stopped",
                       json.dumps({"ticks": self.sim.t, "stalled_ticks": self.clock.stalled_ticks,
                                   "lost": self.clock.lost, "rejected": self.rejected,
                                   "step_us": self.clock.step_us,
                                   "wait_us": self.clock.wait_us,
                                   "stalls": self.clock.stalls,
                                   "fault_holds": self.clock.holds}))
            if presence.is_alive("recorder") and \
                    not presence.wait_for(Keys.RECORDER_ENDED, END_RECEIPT_S):
                log.warning("the recorder did not confirm the run's end within %.0f s; its log "
                            "may lack the last tick", END_RECEIPT_S)
            return 0 if done else 1
        finally:
            presence.close()
            pubs.close()
            cmd_box.close()
            busy_sub.undeclare()
            join_q.undeclare()
            info_q.undeclare()
            token.undeclare()
            if self._ckpt is not None:
                self._ckpt.close()


def serve(conf: zenoh.Config, settings: Settings, world: World, run_id: str, *,
          checkpoint: Path | None = None, join_timeout: float = 60.0,
          wait_recorder: float = 0.0, fault_plan: list[dict] | None = None) -> int:
    """Open a session and serve one run (the `swarm world` command)."""
    stop = StopFlag()
    try:
        with open_session(conf) as session:
            return WorldServer(session, settings, world, run_id, stop=stop,
                               checkpoint=checkpoint, join_timeout=join_timeout,
                               wait_recorder=wait_recorder, fault_plan=fault_plan).run()
    finally:
        stop.restore()
