"""The world server process: owns `WorldSim`, runs the lock-step clock over Zenoh.

Tick t (docs/design.md, the tick):
1. plan the tick's shares (Algorithm 1's schedule for every pair, kept here, so that no
   two robots' bookkeeping has to agree) and publish `robot/<k>/sense` to every alive
   robot, with the peers k shares to (`share_to`) and waits for (`await_from`);
2. collect `robot/<k>/cmd`; publish `world/truth`; step the physics by dt.
Agents exchange their shares directly between 1 and 2; the world does not relay them.
A robot whose liveliness token vanishes is not waited for (it halts and stays as an
obstacle); how step 2 waits for the others is `world_server.clock`'s. Planned agent faults
(`fault_plan`) belong to the clock and land before a tick's senses go out
(`world_server.planned_faults`).
"""

from __future__ import annotations

import json
import logging
import pickle
import threading
import time
from pathlib import Path

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import PROTOCOL_VERSION, Cmd, Event, JoinReply, JoinRequest, RunInfo
from swarm.core.settings import Settings
from swarm.core.world import World
from swarm.runtime.atomic import SlotFile
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import Publishers, StopFlag, open_session, put
from world_server.clock import STALL_S, Clock, Collector
from world_server.planned_faults import PlannedFaults
from world_server.sim import WorldSim

log = logging.getLogger("swarm.world")
END_RECEIPT_S = 2.0  # [s] the longest the world waits for the recorder to confirm its end


class WorldServer:
    """The world server's wiring; `run()` returns when the run ends or is stopped."""

    def __init__(self, session: zenoh.Session, settings: Settings, world: World, run_id: str,
                 *, stop: StopFlag | None = None, checkpoint: Path | None = None,
                 join_timeout: float = 60.0, progress: bool = False,
                 wait_recorder: float = 0.0, fault_plan: list[dict] | None = None):
        self.z = session
        self.settings = settings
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
        # the encoded truth of the last tick done: the checkpoint keeps it, and a resumed
        # world puts it again, since a put can still be in Zenoh's queue when the process
        # is killed just after the checkpoint of the next tick (receivers drop repeats)
        self.last_truth: bytes | None = None
        self._ckpt = SlotFile(checkpoint) if checkpoint is not None else None
        blob = SlotFile.read(checkpoint) if checkpoint is not None else None
        state = pickle.loads(blob) if blob is not None else {}
        if blob is not None:
            self.sim.restore(state["sim"])
            self.joined = set(state["joined"])
            self.clock = state["clock"]
            self.resumed = True
            self.last_truth = state.get("truth")
        self.collector = Collector(self.keys, settings, self.clock, self.stop,
                                   event=self.event, reject=self.reject)
        self.faults = PlannedFaults(session, self.keys, settings, self.sim, self.clock,
                                    self.stop, fault_plan or [], event=self.event,
                                    reject=self.reject, done=state.get("plan_done", 0),
                                    down=state.get("down", {}), resumed=self.resumed,
                                    checkpoint=self.save_checkpoint if self._ckpt else None)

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
            if req.robot >= self.settings.robots:
                reply = JoinReply(accepted=False, settings={}, tick=self.sim.t,
                                  reason=f"this run has robots 0..{self.settings.robots - 1}")
            else:
                with self._lock:
                    rejoin = req.robot in self.joined
                    self.joined.add(req.robot)
                    self.faults.joined(req.robot)
                reply = JoinReply(accepted=True, reason="rejoin" if rejoin else "",
                                  settings=self.settings.to_dict(), tick=self.sim.t)
            query.reply(query.key_expr, reply.encode())
        except MessageError as err:
            self.reject(str(query.key_expr), err)
            query.reply_err(f"join refused: {err}".encode())
        except Exception as exc:  # never raise out of a callback
            log.exception("join handler failed: %s", exc)

    def run_info(self) -> RunInfo:
        return RunInfo(run_id=self.keys.run_id, settings=self.settings.to_dict(),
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
        down = self.faults.down
        tokens = presence.alive()  # one look at the tokens, not one per robot
        alive = {k for k in joined if k not in down and Keys.robot_alive_suffix(k) in tokens}
        for k in range(self.settings.robots):
            if k in down:  # a planned fault's: its state changes with the plan only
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

    def _hold_for_recorder(self, presence: Presence, seen: bool) -> bool:
        """If the run's recorder is gone, hold the clock (up to `tick_timeout`) so that
        the restarted recorder logs the ticks instead of a gap."""
        if presence.is_alive("recorder"):
            return True
        if not seen:
            return False  # a run without a recorder
        self.event("recorder-lost", f"the recorder is gone at tick {self.sim.t}; the clock "
                   f"waits up to {self.settings.tick_timeout:.0f} s for it")
        lost_at = time.monotonic()
        if presence.wait_for("recorder", self.settings.tick_timeout):
            # the loss again, now that a recorder listens: the first one went unlogged
            self.event("recorder-lost", f"the recorder was gone at tick {self.sim.t}; the "
                       f"clock waited {time.monotonic() - lost_at:.1f} s for it")
            self.event("recorder-back", f"the recorder is back at tick {self.sim.t}")
            return True
        self.event("recorder-lost", f"no recorder after {self.settings.tick_timeout:.0f} s; the "
                   "run goes on unlogged", reason="timeout")
        return False

    def save_checkpoint(self) -> None:
        """Every tick, before the next sense goes out (a few kB, written in place into a
        two-slot file): a restarted world resumes at this tick or, if it died in the middle
        of this write, at the one before, which every agent can still answer."""
        with self._lock:
            joined = sorted(self.joined)
        assert self._ckpt is not None
        self._ckpt.write(pickle.dumps(
            {"sim": self.sim.checkpoint(), "joined": joined, "clock": self.clock,
             "truth": self.last_truth, **self.faults.state()},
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
            robots = range(self.settings.robots)
            if all(presence.is_alive(Keys.robot_alive_suffix(k)) for k in robots) \
                    and len(joined) == self.settings.robots:
                return True
            if time.monotonic() > deadline:
                missing = sorted(set(range(self.settings.robots)) - joined)
                log.error("robots %s did not join within %.0f s; start them with "
                          "`swarm agent --id K --run-id %s --connect ...`", missing,
                          self.join_timeout, self.keys.run_id)
                return False
            time.sleep(0.01)
        return False

    def run(self) -> int:
        """Serve the run; 0 when every tick completed."""
        k = self.keys
        s = self.settings
        token = declare_token(self.z, k.prefix, "world")
        join_q = self.z.declare_queryable(k.join, self._on_join)
        info_q = self.z.declare_queryable(k.info, self._on_info)
        progress_q = self.z.declare_queryable(k.progress, self.collector.on_progress)
        cmd_box = Mailbox(self.z, k.all_cmds, capacity=4096)
        busy_sub = self.z.declare_subscriber(k.all_busy, self.collector.on_busy)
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
            if self.faults.plan and not presence.wait_for(Keys.LAUNCHER, self.join_timeout):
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
                self.faults.apply_due(presence)
                # a planned kill of the recorder just now: the restarted one logs this tick
                recorder_seen = self._hold_for_recorder(presence, recorder_seen)
                alive = self._alive_now(presence)
                c0 = time.perf_counter()
                senses = self.sim.sense_all()
                for r, sense in senses.items():
                    if r in alive:
                        pubs.put(k.sense(r), sense.encode())
                c1 = time.perf_counter()
                cmds = self.collector.collect(cmd_box, Cmd, t, set(senses) & alive, presence)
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
                                   "fault_holds": self.clock.holds,
                                   "wall_s": round(time.monotonic() - t_wall, 3)}))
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
            progress_q.undeclare()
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
