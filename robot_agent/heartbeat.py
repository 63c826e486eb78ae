"""An agent's word that it is alive in a tick, and what it hears of its peers'
(`robot/<k>/busy`).

Once a tick has lasted longer than a period, a thread of the agent puts a `Busy` with `of`
= WORKING every period until the next tick begins: the world waits for a robot that says
so, and so do the peers waiting for its share (at work on it, or sent and in flight: the
transport loses nothing from a live sender, so only a death or a silence ends that wait).
Heartbeats go at a priority above the data, so a router queue full of shares does not
hold them back, and may be dropped (the next one comes a period later), so a slow
receiver never holds the router up for them. A frozen process says nothing, and is then waited for only as long as
the patience with silence.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import Busy

log = logging.getLogger("swarm.agent")
WORKING = 0  # `Busy.of` of a heartbeat: the agent's own work on a tick, which always ends


class Heartbeat:
    """Robot `robot`'s heartbeat thread and its peers' last heartbeats."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot: int):
        self.z = session
        self.keys = keys
        self.id = robot
        # the tick this agent is in (its phase 1 began), and since when (None: not yet)
        self.working: tuple[int, float] | None = None
        self.heard: dict[int, tuple[int, float]] = {}  # peer -> (tick, when) of its last
        self.max_bytes = 1 << 16
        self._quit = threading.Event()
        self._sub: zenoh.Subscriber | None = None

    def start(self, every: float, max_bytes: int) -> None:
        """Hear the peers and say so every `every` seconds while at work."""
        self.max_bytes = max_bytes
        self._sub = self.z.declare_subscriber(self.keys.all_busy, self.on_busy)
        threading.Thread(target=self.beat, args=(every,), daemon=True,
                         name=f"heartbeat-{self.id}").start()

    def close(self) -> None:
        self._quit.set()
        if self._sub is not None:
            self._sub.undeclare()

    def beat(self, every: float) -> None:
        """(its own thread) Put a heartbeat every `every` s once a tick has lasted that long."""
        last = 0.0
        while not self._quit.wait(every / 4):
            working = self.working
            now = time.monotonic()
            if working is None or now - max(working[1], last) < every:
                continue
            last = now
            self.z.put(self.keys.busy(self.id),
                       Busy(t=working[0], robot=self.id, done=0, of=WORKING).encode(),
                       congestion_control=zenoh.CongestionControl.DROP,
                       priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)

    def on_busy(self, sample: zenoh.Sample) -> None:
        """`robot/<j>/busy` (zenoh's thread). A malformed one is dropped here without a
        word: the world, which takes the same key, counts and logs it."""
        try:
            j = self.keys.robot_of(str(sample.key_expr))
            if j is None or j == self.id:
                return
            msg = Busy.decode(sample.payload.to_bytes(), sender=j, max_bytes=self.max_bytes)
            if msg.of == WORKING:
                self.heard[j] = (msg.t, time.monotonic())
        except MessageError:
            return
        except Exception as exc:  # never raise out of a callback
            log.exception("busy handler failed: %s", exc)

    def heard_at(self, j: int, t: int) -> float:
        """When peer j last said it was at work on tick t-1 or t (0: never)."""
        bt, at = self.heard.get(j, (-1, 0.0))
        return at if t - 1 <= bt <= t else 0.0
