"""Planned faults, carried out by the world's clock (DESIGN section 7).

Before the sense of tick T the world holds the clock, asks the agent to confirm that tick
T-1 is done (`robot/<k>/hold`), has the launcher carry the fault out (`launcher/fault`)
and registers its effect itself (death, rejoin, freeze, thaw at T), never from when
liveliness changes. The router's faults, and the kills of the recorder and of the world
itself, are asked for the same way, so each lands at its tick.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import FaultStep
from swarm.core.settings import Settings
from swarm.runtime.transport.presence import Presence
from swarm.runtime.transport.session import StopFlag, timed_out
from world_server.clock import Clock
from world_server.sim import WorldSim

log = logging.getLogger("swarm.world")
RECEIPT_S = 10.0  # [s] for the recorder to confirm a planned victim's last status
PROCESSES = {-1: "router", -2: "recorder", -3: "world"}  # the plan's "robot" of a process
WORLD = -3


class PlannedFaults:
    """A run's fault plan ({action, robot, tick, order} each; robot -1 is the router, -2
    the recorder, -3 the world), in the order the faults land, and what the plan has
    done: `done` of them carried out, `down` the robots it took down ("killed"/"frozen":
    the plan's state, not liveliness's). `event` and `reject` are the world's (they put
    on `world/events`). A `resumed` world was killed by the plan's next fault (nothing
    else brings it back)."""

    def __init__(self, session: zenoh.Session, keys: Keys, settings: Settings, sim: WorldSim,
                 clock: Clock, stop: StopFlag, plan: list[dict], *,
                 event: Callable[..., None], reject: Callable[[str, MessageError], None],
                 done: int = 0, down: dict[int, str] | None = None, resumed: bool = False,
                 checkpoint: Callable[[], None] | None = None):
        self.session = session
        self.keys = keys
        self.settings = settings
        self.sim = sim
        self.clock = clock
        self.stop = stop
        self.plan = sorted(plan, key=lambda f: (f["tick"], f["order"]))
        self.done = done  # how many of them have been carried out
        self.down: dict[int, str] = dict(down or {})
        self.event = event
        self.reject = reject
        self.join_seq: dict[int, int] = {}  # joins per robot (a planned restart waits for one)
        self.resumed = resumed
        self.checkpoint = checkpoint
        self._lock = threading.Lock()

    def joined(self, k: int) -> None:
        """Robot k has joined (zenoh's thread): a planned restart waits for this."""
        with self._lock:
            self.join_seq[k] = self.join_seq.get(k, 0) + 1

    def state(self) -> dict[str, Any]:
        """What a world checkpoint keeps of the plan."""
        return {"plan_done": self.done, "down": self.down}

    def ask(self, key: str, step: FaultStep, timeout: float) -> FaultStep | None:
        """One query of a fault step; the reply, or None (no answer within `timeout`)."""
        deadline = time.monotonic() + timeout
        while not self.stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            # each reply as it comes: the default consolidation holds replies until every
            # route has answered, which a router coming back can delay to the timeout
            for reply in self.session.get(key, payload=step.encode(), timeout=min(left, 5.0),
                                          consolidation=zenoh.ConsolidationMode.NONE):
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
        reply = self.ask(self.keys.hold(k), FaultStep(t=t - 1, robot=k, action="hold"),
                          self.settings.tick_timeout)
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
            reply = self.ask(self.keys.recorder_receipt, step, deadline - time.monotonic())
            if reply is None:
                break
            if reply.ok:
                return
            self.stop.wait(0.005)
        log.warning("the recorder did not confirm robot %d's status of tick %d within %.0f s; "
                    "the log may lack it", k, logged, RECEIPT_S)

    def _launcher_do(self, action: str, k: int) -> bool:
        reply = self.ask(self.keys.launcher_fault,
                         FaultStep(t=self.sim.t, robot=k, action=action),
                         self.settings.tick_timeout)
        if reply is None or not reply.ok:
            what = f"the {PROCESSES[k]}" if k < 0 else f"robot {k}"
            self.event("fault-failed", f"the launcher did not {action} {what} at tick "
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
        presence.wait_gone(Keys.robot_alive_suffix(k), self.settings.tick_timeout)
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
        if k < 0:
            self._process_fault(PROCESSES[k], action, k, presence)
            return None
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
            reply = self.ask(self.keys.hold(k), FaultStep(t=t, robot=k, action="resume"),
                              self.settings.tick_timeout) if ok else None
            ok = reply is not None and reply.ok and \
                presence.wait_for(suffix, self.settings.tick_timeout)
            self.down.pop(k, None)
            if ok:
                self.sim.set_alive(k, True)
                self.event("thaw", f"robot {k} thawed as planned: answers again from tick {t}",
                           robot=k, reason="planned")
            else:
                self.event("thaw-failed", f"robot {k} did not answer within "
                           f"{self.settings.tick_timeout:.0f} s of its planned thaw at tick {t}",
                           robot=k, reason="planned-timeout")
        return None

    def _process_fault(self, name: str, action: str, k: int, presence: Presence) -> None:
        """A fault of the router (the peers' direct links carry the clock meanwhile), the
        recorder (the world then holds the clock until one is back) or the world itself
        (its checkpoint of the tick before is on disk; the launcher restarts it)."""
        text = f"planned {action} of the {name} at tick {self.sim.t}"
        if name == "world" and self.resumed:
            # this world's predecessor was killed here; it is not asked for again
            self.resumed = False
            self.event("fault", f"{text}: carried out, and the world resumed", reason=action)
            return
        if name == "recorder" and action == "kill":
            # no log to put it in: the launcher logs the kill with the restart, in order
            if self._launcher_do(action, k):
                presence.wait_gone("recorder", self.settings.tick_timeout)
            return
        self.event("fault", text, reason=action)
        if name == "world" and self.checkpoint is not None:
            # the faults done at this tick are in it: the resumed world goes on from here
            self.checkpoint()
        self._launcher_do(action, k)

    def _await_joins(self, pending: dict[int, tuple[int, float]], presence: Presence) -> None:
        """The restarted robots of `pending` (robot -> (join count before, when the fault
        began)) join together: each is back once it has joined again and its token shows,
        or reported failed after `tick_timeout`."""
        t = self.sim.t
        deadline = time.monotonic() + self.settings.tick_timeout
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
                            k, t, self.settings.tick_timeout)
                self.event("restart-failed", f"robot {k}'s planned restart at tick {t} did "
                           f"not join within {self.settings.tick_timeout:.0f} s; it is treated "
                           "as an unplanned fault from now on and rejoins whenever it shows",
                           robot=k, reason="planned-timeout")
            else:
                self.sim.set_alive(k, True)
                self.event("rejoin", f"robot {k} restarted as planned and back at tick {t}",
                           robot=k, reason="planned")
            self.clock.holds.append((t, "restart", k, round(time.monotonic() - pending[k][1],
                                                            3)))
        pending.clear()

    def apply_due(self, presence: Presence) -> None:
        """The planned faults due at this tick, in plan order, before its senses go out.
        The restarts of one tick are all under way before their joins are awaited."""
        pending: dict[int, tuple[int, float]] = {}
        while (self.done < len(self.plan) and not self.stop.is_set()
               and self.plan[self.done]["tick"] <= self.sim.t):
            f = self.plan[self.done]
            k = int(f["robot"])
            if k in pending:  # a second fault on a robot coming back: once it is back
                self._await_joins(pending, presence)
            began = time.monotonic()
            resuming = k == WORLD and self.resumed  # its predecessor held the clock for it
            seq = self._apply_fault(f, presence)
            if seq is not None:
                pending[k] = (seq, began)
            elif not resuming:
                self.clock.holds.append((self.sim.t, f["action"], k,
                                         round(time.monotonic() - began, 3)))
            self.done += 1
        if pending:
            self._await_joins(pending, presence)
