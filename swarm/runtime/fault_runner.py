"""The launcher's side of a run's planned faults: each carried out on a child process.

Every fault that lands while the clock runs belongs to it: agent and router faults, and
the kills (and a recorder's freeze and thaw) of the world and the recorder. The world
holds the tick and asks for each on `launcher/fault` (`FaultRunner.on_fault`), and gets a
reply once it has taken effect, so each lands at its tick however far behind the launcher
follows. The world, the agents and the recorder are peers linked to one another directly,
so the clock goes on while the router is down; a launcher with a router fault to carry out
is a peer too, so that the world reaches it then. The restarts of the world and the
recorder cannot be asked for by the clock (a dead world stops it, and the world holds it
while the recorder is away): the launcher fires them once the process has been down a
moment (`FaultRunner.fire_due`).

The events of a recorder's kill and restart are put once the recorder is back (its token
seen again after it went): put while it is away, nothing would log them.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgspec

from swarm.core.faults import Fault
from swarm.core.keys import Keys
from swarm.core.messages import Event, FaultStep, MessageError
from swarm.runtime.children import Children

STALLED_RESTART_S = 1.0  # [s] a dead world or recorder (the clock waits for each) is down before its restart fires
ROUTER = -1  # the "robot" of a router fault in the clock's plan and its fault steps
RECORDER = -2  # ... of a recorder fault
WORLD = -3  # ... of a world fault
PROCESS_IDS = {"router": ROUTER, "recorder": RECORDER, "world": WORLD}
PROCESS_NAMES = {v: k for k, v in PROCESS_IDS.items()}
ROUTER_READY_S = 20.0  # [s] for a restarted router to listen


def on_clock(fault: Fault) -> bool:
    """Whether the world's clock carries `fault` out: all but a restart of the world or
    the recorder, which the clock, standing, waits for."""
    return fault.robot >= 0 or fault.target == "router" or fault.action != "restart"


def clock_id(fault: Fault) -> int:
    """The "robot" of `fault` in the clock's plan: K for robot-K, else its process's id
    (the router -1, the recorder -2, the world -3)."""
    return fault.robot if fault.target.startswith("robot-") else PROCESS_IDS[fault.target]


def clock_steps(faults: list[Fault]) -> set[tuple[str, int, int]]:
    """(action, robot, tick) the clock may ask for on `launcher/fault`: the plan's faults
    on the clock (a process as its `clock_id`), and the kill that a restart of a robot
    still up begins with."""
    clock = [f for f in faults if on_clock(f)]
    return {(f.action, clock_id(f), f.tick) for f in clock} | {
        ("kill", f.robot, f.tick) for f in clock if f.action == "restart" and f.robot >= 0}


def check_router_faults(faults: list[Fault], *, robots: int, profile: str | None,
                        mesh_robots: int) -> None:
    """Refuse a router fault the clock cannot carry out; ValueError names the flag. With
    the secure profile, or past `mesh_robots` robots, the agents are the router's clients:
    a router down cuts every one of them off from the world, which drops them as dead."""
    from swarm.core.faults import flag_of

    clients = ("the secure profile makes every process a client of the router"
               if profile == "secure" else
               f"past {mesh_robots} robots (--robots {robots}) the agents are clients of "
               "the router" if robots > mesh_robots else None)
    for f in faults:
        if f.target == "router" and clients:
            raise ValueError(f"{flag_of(f, faults)}: {clients}, so while it is down no agent "
                             "reaches the world and the world drops them all as dead; a "
                             "router fault needs a run whose processes are peers")


def step_done(asked: FaultStep) -> FaultStep:
    """The reply to a fault step carried out."""
    return FaultStep(t=asked.t, robot=asked.robot, action=asked.action, ok=True)


def step_refused(asked: FaultStep, why: str) -> FaultStep:
    """The reply to a fault step not carried out: the step asked for, not ok, and why."""
    return FaultStep(t=asked.t, robot=asked.robot, action=asked.action, ok=False,
                     detail=why[:4000])


class FaultRunner:
    """Carries out a run's planned faults on `children`, and keeps the record of them
    (`injected`, which the summary reports) and of the clock's requests it refused."""

    def __init__(self, children: Children, faults: list[Fault], run_id: str, *,
                 quiet: bool = False):
        self.children = children
        self.keys = Keys(run_id)
        self.quiet = quiet
        # the clock asks for its faults on `launcher/fault`; the restarts of the world and
        # the recorder are timed here
        self.clock_faults = [f for f in faults if on_clock(f)]
        self.timed = sorted((f for f in faults if not on_clock(f)),
                            key=lambda f: (f.tick, f.order))
        self.planned = list(faults)
        self.carried: set[tuple[str, str, int]] = set()  # (action, target, tick asked) done
        # what the clock may ask for; any other request is refused, counted and logged
        self.clock_steps = clock_steps(faults)
        self.refused_steps = 0
        self.injected: list[dict[str, Any]] = []  # faults carried out (also on world/events)
        self.down_since: dict[str, float] = {}
        self.session: Any = None  # the launcher's Zenoh session, for the faults' events
        self.started = time.monotonic()
        self.followed_since = self.started  # when the launcher began to follow the clock
        self._resumes: list[tuple[dict[str, Any], float, int]] = []  # (record, since, tick)
        self._lock = threading.Lock()
        # the log is away from a planned kill of the recorder until its token shows again
        # after it went; events meanwhile wait in `_unlogged`
        self._log_lock = threading.Lock()
        self._log_away = False
        self._recorder_went = False
        self._unlogged: list[Event] = []
        self._presence: Any = None
        self._router_up: threading.Thread | None = None

    @property
    def peer(self) -> bool:
        """Whether the launcher must be a peer: the world asks it for a router fault while
        no router carries the question."""
        return any(f.target == "router" for f in self.clock_faults)

    def fault_plan(self) -> list[dict[str, Any]]:
        """The clock's faults as the world reads them (`swarm world --fault-plan`; robot
        -1 is the router, -2 the recorder, -3 the world)."""
        return [{"action": f.action, "robot": clock_id(f), "tick": f.tick, "order": f.order}
                for f in self.clock_faults]

    def follow(self, session: Any) -> None:
        """From now on the clock is followed on `session`; the faults' events go there."""
        from swarm.runtime.transport.presence import Presence

        self.session = session
        self.followed_since = time.monotonic()
        self._presence = Presence(session, self.keys.prefix, on_join=self._recorder_joined,
                                  on_leave=self._recorder_left)

    def unfollow(self) -> None:
        """The clock is no longer followed: events still waiting for the recorder go out
        now (a recorder that came back unseen may log them yet), and the watch ends."""
        if self._presence is not None:
            self._presence.close()
            self._presence = None
        self._flush_unlogged()

    def inject(self, fault: Fault) -> None:
        """Carry out one planned fault on a child process."""
        with self._lock:
            name = fault.target
            if fault.action == "kill":
                # marked down first: the supervisor must never see a killed world that the
                # plan does not bring back
                self.down_since[name] = time.monotonic()
                self.children.kill(name)
            elif fault.action == "restart" and name == "router":
                self._restart_router()
            elif fault.action == "restart":
                self.children.restart(name)
                self.down_since.pop(name, None)
            elif fault.action == "freeze":
                self.children.freeze(name)
            elif fault.action == "thaw":
                self.children.thaw(name)

    def _router_ready(self) -> Path:
        args = self.children.args["router"]
        return Path(args[args.index("--ready-file") + 1])

    def _restart_router(self) -> None:
        """Start the router again (`watch_router` then sees whether it listens)."""
        self._router_ready().unlink(missing_ok=True)
        self.children.restart("router")
        self.down_since.pop("router", None)

    def watch_router(self, record: dict[str, Any]) -> None:
        """Whether the router restarted as `record` says comes to listen (its ready file is
        back) is watched on a thread: the clock's reply must go before the peers connect
        to it again, or the world's query can be held until its timeout."""
        self._router_up = threading.Thread(target=self._await_router, args=(record,),
                                           name="router-ready", daemon=True)
        self._router_up.start()

    def _await_router(self, record: dict[str, Any]) -> None:
        """The restarted router listens: its record says after how long. If it never does,
        the restart did not take place: it is struck off, logged and said."""
        began = time.monotonic()
        try:
            self.children.wait_ready("router", self._router_ready(), ROUTER_READY_S)
        except RuntimeError as exc:
            with self._lock:
                self.injected.remove(record)
                self.carried.discard(("restart", "router", record["tick"]))
            text = f"launcher: the router restarted at tick {record['tick']} never listened: {exc}"
            self._put_event(Event(t=record["tick"], kind="fault-failed", robot=ROUTER,
                                  source="launcher", reason="restart", text=text))
            self._say(text)
            return
        record["listening_after_s"] = round(time.monotonic() - began, 3)

    def router_settled(self, timeout: float = ROUTER_READY_S + 5) -> None:
        """Wait (bounded) until a restarted router's fate is known, before the missed
        faults are counted."""
        if self._router_up is not None:
            self._router_up.join(timeout)

    # -- restarts of the world and the recorder: timed by the ticks seen ---------------
    def world_comes_back(self) -> bool:
        """The world is down from a planned kill and a restart of it is still to come (a
        world that died by itself is not what the plan restarts)."""
        return "world" in self.down_since and any(
            f.target == "world" and f.action == "restart" for f in self.timed)

    def fire_due(self, done: int) -> None:
        """Carry out the timed faults due once `done` ticks are done, or whose process has
        been down `STALLED_RESTART_S`, in plan order."""
        for fault in list(self.timed):
            down = self.down_since.get(fault.target)
            stalled = (fault.action == "restart" and fault.target in ("world", "recorder")
                       and down is not None and time.monotonic() - down > STALLED_RESTART_S)
            if fault.tick <= done or stalled:
                self.timed.remove(fault)
                self.inject(fault)
                self.carried.add((fault.action, fault.target, fault.tick))
                self._note(fault, done)
                self._resumes.append((self.injected[-1], time.monotonic(), done))

    def missed(self) -> list[Fault]:
        """The planned faults never carried out (the run ended first, or the step failed)."""
        return [f for f in self.planned if (f.action, f.target, f.tick) not in self.carried]

    def clock_moved(self, done: int) -> None:
        """`done` ticks are done: a timed fault's record gets how long the clock stood."""
        for item in list(self._resumes):
            record, since, at = item
            if done > at + 1:
                record["clock_resumed_after_s"] = round(time.monotonic() - since, 3)
                self._resumes.remove(item)

    def _note(self, fault: Fault, done: int) -> None:
        text = f"launcher: {fault.describe()} at tick {done}"
        record = {"tick": done, "action": fault.action, "target": fault.target,
                  "wall_s": round(time.monotonic() - self.followed_since, 3)}
        if fault.tick != done:
            record["asked_tick"] = fault.tick
            stands = ("the clock stands while the world is down" if fault.target == "world"
                      else f"the world holds the clock while the {fault.target} is away")
            text += (f" (asked for {fault.tick}: {stands}, so its restart comes once it has "
                     f"been down {STALLED_RESTART_S:g} s)" if fault.tick > done
                     else f" (asked for {fault.tick}, the first tick seen after it)")
        self.injected.append(record)
        self.children.note(fault.target, f"{fault.describe()} at tick {done} (planned for "
                                         f"tick {fault.tick})")
        event = Event(t=done, kind="fault", robot=fault.robot, source="launcher",
                      reason=fault.action, text=text)
        with self._log_lock:
            held = self._log_away
            if held:
                self._unlogged.append(event)
        if not held:
            self._put_event(event)
        self._say(text)

    # -- the log's own outage: events held until the recorder is back -------------------
    def _recorder_left(self, suffix: str) -> None:
        if suffix == "recorder":
            with self._log_lock:
                self._recorder_went = True

    def _recorder_joined(self, suffix: str) -> None:
        """zenoh's thread: a recorder's token shows. Once one has gone since the log went
        away, this is the recorder back (its subscriptions precede its token): the held
        events go out."""
        if suffix != "recorder":
            return
        with self._log_lock:
            back = self._log_away and self._recorder_went
            self._recorder_went = False
            if back:
                self._log_away = False
        if back:
            self._flush_unlogged()

    def _flush_unlogged(self) -> None:
        with self._log_lock:
            events, self._unlogged = self._unlogged, []
        for event in events:
            self._put_event(msgspec.structs.replace(
                event, text=f"{event.text}; logged once the recorder was back"))

    # -- agents: the clock's requests on `launcher/fault` -------------------------------
    def on_fault(self, query: Any) -> None:
        """`launcher/fault` (zenoh's thread): the world's clock has reached a planned agent
        fault and holds it; carry the fault out on the process and reply once it has taken
        effect (killed: reaped; restarted: spawned; frozen: stopped; thawed: continued).
        A step not carried out is answered with that step, not ok, and why."""
        asked: FaultStep | None = None
        try:
            asked = FaultStep.decode(query.payload.to_bytes() if query.payload else b"")
            if (asked.action, asked.robot, asked.t) not in self.clock_steps:
                raise MessageError("unplanned", f"{asked.action} of robot {asked.robot} at "
                                   f"tick {asked.t} is not in the run's fault plan")
            fault = Fault(asked.action, PROCESS_NAMES.get(asked.robot, f"robot-{asked.robot}"),
                          asked.t)
            if asked.robot < 0 and (fault.action, fault.target, asked.t) in self.carried:
                # asked again (its reply was lost): done once, not again
                query.reply(query.key_expr, step_done(asked).encode())
                return
            began = time.monotonic()
            if fault.target == "recorder" and fault.action == "kill":
                with self._log_lock:  # the launcher's events wait for the next recorder
                    self._log_away = True
            self.inject(fault)
            record = {"tick": asked.t, "action": asked.action, "target": fault.target,
                      "wall_s": round(began - self.started, 3), "clock": True,
                      "took_s": round(time.monotonic() - began, 3)}
            self.injected.append(record)
            self.carried.add((fault.action, fault.target, asked.t))
            if fault.target == "recorder" and fault.action == "kill":
                # the world cannot log it (no log): it goes out with the restart's, in order
                with self._log_lock:
                    self._unlogged.append(Event(
                        t=asked.t, kind="fault", robot=fault.robot, source="launcher",
                        reason="kill", text=f"launcher: {fault.describe()} at tick {asked.t} "
                        "(clock held)"))
            if fault.target == "router" and fault.action == "restart":
                self.watch_router(record)
            self._say(f"launcher: {fault.describe()} at tick {asked.t} (clock held)")
            self.children.note(fault.target, f"{fault.describe()} at tick {asked.t} (planned)")
            query.reply(query.key_expr, step_done(asked).encode())
        except MessageError as err:
            self.refused_steps += 1
            print(f"launcher: refused a request on launcher/fault: {err}", file=sys.stderr)
            self._answer_refused(query, asked, f"fault refused: {err}")
            self._put_event(Event(t=0, kind="rejected", robot=-1, source="launcher",
                                  reason=err.reason, text=f"launcher refused {err.detail}"))
        except Exception as exc:  # never raise out of a callback: the world hears it failed
            self._answer_refused(query, asked, f"{type(exc).__name__}: {exc}")

    @staticmethod
    def _answer_refused(query: Any, asked: FaultStep | None, why: str) -> None:
        """A request that decoded gets its own step back, not ok; one that did not, an
        error reply (there is no step to answer with)."""
        try:
            if asked is None:
                query.reply_err(why.encode())
            else:
                query.reply(query.key_expr, step_refused(asked, why).encode())
        except Exception:
            pass

    def _put_event(self, event: Event) -> None:
        from swarm.runtime.transport.session import put

        payload = event.encode()  # a bad event is a bug here, not a network's fault
        try:
            put(self.session, self.keys.events, payload)
        except Exception:  # the router may be the one that is down
            pass

    def _say(self, text: str) -> None:
        if not self.quiet:
            from tqdm import tqdm

            tqdm.write(text, file=sys.stderr)
