"""The lock-step clock's bookkeeping and its collection of one tick's commands.

A robot whose liveliness token vanishes is not waited for; a robot silent past
`tick_timeout` (no cmd, and no `busy` saying that a long tick is under way) is skipped for
that tick and counted as lost.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import Busy, Cmd, Progress
from swarm.core.settings import Settings
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence
from swarm.runtime.transport.session import StopFlag

log = logging.getLogger("swarm.world")
STALL_S = 0.5  # [s] a tick that takes longer is reported as a stall of the clock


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


class Collector:
    """Collects each tick's commands from the robots, waiting for each as long as it is
    alive and not silent past `tick_timeout`; `event` and `reject` are the world's."""

    def __init__(self, keys: Keys, settings: Settings, clock: Clock, stop: StopFlag, *,
                 event: Callable[..., None], reject: Callable[[str, MessageError], None]):
        self.keys = keys
        self.settings = settings
        self.clock = clock
        self.stop = stop
        self.event = event
        self.reject = reject
        self.busy: dict[int, tuple[int, float]] = {}  # robot -> (tick, when) of its last Busy
        # the tick being collected, whose cmd is in and who is owed: `collect`'s own dict and
        # set, changed under the lock; a `Progress` is made of them only when asked for
        self._lock = threading.Lock()
        self._stand: tuple[int, dict[int, Cmd], set[int]] = (0, {}, set())

    @property
    def progress(self) -> Progress:
        with self._lock:
            t, got, waiting = self._stand
            return Progress(t=t, done=tuple(sorted(got)), waiting=tuple(sorted(waiting)))

    def on_progress(self, query: zenoh.Query) -> None:
        """`world/progress` (zenoh's thread): an agent asks before it gives up on a share."""
        try:
            query.reply(query.key_expr, self.progress.encode())
        except Exception as exc:  # never raise out of a callback
            log.exception("progress handler failed: %s", exc)

    def on_busy(self, sample: zenoh.Sample) -> None:
        """`robot/<k>/busy` (zenoh's thread): robot k is still working on a tick."""
        key = str(sample.key_expr)
        try:
            k = self.keys.robot_of(key)
            if k is None:
                raise MessageError("key", "not a robot key")
            msg = Busy.decode(sample.payload.to_bytes(), sender=k,
                              max_bytes=self.settings.max_message_bytes)
            self.busy[k] = (msg.t, time.monotonic())
        except MessageError as err:
            self.reject(key, err)
        except Exception as exc:  # never raise out of a callback
            log.exception("busy handler failed: %s", exc)

    def deadline(self, k: int, t: int, start: float) -> float:
        """When robot k counts as late for tick t: `tick_timeout` after the tick began or
        after the robot last said it was still working on t (or on t-1's phase 2),
        whichever is later."""
        bt, at = self.busy.get(k, (-1, 0.0))
        return (max(start, at) if t - 1 <= bt <= t else start) + self.settings.tick_timeout

    def collect(self, box: Mailbox, kind: type[Cmd], t: int, expect: set[int],
                 presence: Presence) -> dict[int, Cmd]:
        """Messages of `kind` for tick t from every robot of `expect` that stays alive and
        is not silent for longer than `tick_timeout` (a `Busy` ends a silence)."""
        got: dict[int, Cmd] = {}
        start = time.monotonic()
        waiting = set(expect)
        late: set[int] = set()
        with self._lock:
            self._stand = (t, got, waiting)
        while waiting and not self.stop.is_set():
            item = box.get(timeout=0.05)
            if item is None:
                gone = {k for k in waiting
                        if not presence.is_alive(Keys.robot_alive_suffix(k))}
                now = time.monotonic()
                late |= {k for k in waiting - gone if now > self.deadline(k, t, start)}
                with self._lock:
                    waiting -= gone | late
                continue
            key, payload = item
            k = self.keys.robot_of(key)
            try:
                if k is None:
                    raise MessageError("key", "not a robot key")
                msg = kind.decode(payload, sender=k, max_bytes=self.settings.max_message_bytes)
                if msg.t != t:
                    raise MessageError("stale" if msg.t < t else "future",
                                       f"{kind.TYPE} for tick {msg.t} during tick {t}")
                if k not in expect:
                    raise MessageError("unexpected", f"robot {k} is not in this tick")
            except MessageError as err:
                self.reject(key, err)
                continue
            with self._lock:
                got[k] = msg
                waiting.discard(k)
            late.discard(k)
        for r in sorted(late):
            self.clock.lost[r] = self.clock.lost.get(r, 0) + 1
            self.event("late", f"robot {r} sent no {kind.TYPE} for tick {t} and no word of "
                       f"progress for {self.settings.tick_timeout} s; it stands still this tick",
                       robot=r)
        if late:
            self.clock.stalled_ticks += 1
        return got
