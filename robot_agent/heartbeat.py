"""An agent's word that it is at work, and what it hears of its peers' (`robot/<k>/busy`).

While a phase of a tick runs longer than a period, a thread of the agent puts a `Busy` with
`of` = WORKING every period; while it waits for shares or merges them, the agent's loop
puts one with `of` >= 1 as often. Either is a word that the robot is alive and on that
tick: the world waits for it, and so do the peers waiting for its share, which it put
before it began to wait and which a live link delivers. A frozen or starved process says
nothing, and is then waited for only as long as the patience with silence.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import Busy
from swarm.runtime.transport.session import put

log = logging.getLogger("swarm.agent")
WORKING = 0  # `Busy.of` of a heartbeat: the agent's own work on a tick, which always ends


class Heartbeat:
    """Robot `robot`'s heartbeat thread and its peers' last heartbeats."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot: int):
        self.z = session
        self.keys = keys
        self.id = robot
        # the tick whose phase 1 or 2 runs now, and since when (None: waiting)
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
        """(its own thread) Put a heartbeat every `every` s while a phase runs that long."""
        last = 0.0
        # looked at twice a period: beats go 1 to 1.5 periods apart, far within the patience
        # with silence, and each wake-up of this thread takes the GIL from the agent's loop
        while not self._quit.wait(every / 2):
            working = self.working
            now = time.monotonic()
            if working is None or now - max(working[1], last) < every:
                continue
            last = now
            put(self.z, self.keys.busy(self.id),
                Busy(t=working[0], robot=self.id, done=0, of=WORKING).encode())

    def on_busy(self, sample: zenoh.Sample) -> None:
        """`robot/<j>/busy` (zenoh's thread). A malformed one is dropped here without a
        word: the world, which takes the same key, counts and logs it."""
        try:
            j = self.keys.robot_of(str(sample.key_expr))
            if j is None or j == self.id:
                return
            msg = Busy.decode(sample.payload.to_bytes(), sender=j, max_bytes=self.max_bytes)
            self.heard[j] = (msg.t, time.monotonic())
        except MessageError:
            return
        except Exception as exc:  # never raise out of a callback
            log.exception("busy handler failed: %s", exc)

    def heard_at(self, j: int, t: int) -> float:
        """When peer j last said it was at work or waiting on tick t-1 or t (0: never)."""
        bt, at = self.heard.get(j, (-1, 0.0))
        return at if t - 1 <= bt <= t else 0.0
