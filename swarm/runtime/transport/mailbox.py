"""A mailbox: one subscriber's messages queued for a thread that takes them in order."""

from __future__ import annotations

import atexit
import logging
import os
import threading
import time
import weakref
from collections.abc import Iterator, Sequence
from typing import Any

import zenoh

log = logging.getLogger(__name__)


_WAKE = b"\x00swarm-mailbox-wake:"  # a wake-up's payload prefix (never a msgpack message)


_LIVE: weakref.WeakSet[Mailbox] = weakref.WeakSet()  # mailboxes whose waker may run


@atexit.register
def _stop_wakers() -> None:
    """Stop every waker before the interpreter ends: one killed while inside zenoh (it puts
    its wake-ups there) aborts the process."""
    boxes = list(_LIVE)
    for box in boxes:
        box._closed = True
        box._kick.set()
    for box in boxes:
        if box._waker is not None:
            box._waker.join(1.0)


def _wake_key(expr: str) -> str:
    """A key that the key expression `expr` matches, for the mailbox's own wake-ups."""
    chunks = ["_mailbox_wake" if "*" in c else c for c in expr.split("/")]
    return "/".join(chunks)


class Mailbox:
    """Messages on key expressions, queued until the owner's main loop reads them.

    The first key expression feeds a zenoh FIFO channel that the reader blocks on inside
    zenoh (`get`), so a message reaches the main thread without passing through another
    Python thread, which costs less CPU per message than a callback thread that hands it
    over. Further key expressions (the agent's shares) go through a callback that queues
    the message and wakes the reader. What the loop sees depends only on what arrived, in
    arrival order per key expression.

    `get(timeout)` must return when nothing came: a waker thread, asleep until the deadline
    of the get that blocks (or until a get blocks), puts a wake-up on a key the expression
    matches, for this session only (`Locality.SESSION_LOCAL`: it never reaches the
    network). So it wakes about once per timeout while gets block, and not at all while
    none does (a long computation between gets costs no wake-ups). A full channel (`capacity`
    messages waiting) holds zenoh back instead of dropping messages, so a flood is read,
    validated and counted by its reader like any other message. DELETE samples are
    skipped, and so are wake-ups of other mailboxes of the same session.
    """

    def __init__(self, session: zenoh.Session, key: str | Sequence[str], *,
                 capacity: int = 4096) -> None:
        from collections import deque

        keys = [key] if isinstance(key, str) else list(key)
        self.key = keys[0] if len(keys) == 1 else ",".join(keys)
        self.capacity = capacity
        self._z = session
        self._token = _WAKE + os.urandom(8).hex().encode()
        self._wake_key = _wake_key(keys[0])
        self._gen = 0  # the last blocking `get` (its wake-ups name it)
        # (gen, when it times out) of the get that blocks now, set and read as one; None:
        # no get blocks
        self._blocking: tuple[int, float] | None = None
        self._idle = False  # the waker waits for a get to block (`_kick`)
        self._kick = threading.Event()  # set by a get that blocks while the waker is idle
        # the deadline the waker's timed wait ends at: a get due sooner kicks it
        self._until = float("inf")
        self._closed = False
        self._waker: threading.Thread | None = None
        self._extra: deque[tuple[str, bytes]] = deque()  # what the callbacks queued
        self._sub = session.declare_subscriber(keys[0], zenoh.handlers.FifoChannel(capacity))
        self._others = [session.declare_subscriber(k, self._on_sample) for k in keys[1:]]
        _LIVE.add(self)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Callback of the further key expressions: queue, and wake a blocked reader."""
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            self._extra.append((str(sample.key_expr), sample.payload.to_bytes()))
            if self._blocking is not None:
                self._wake(-1)
        except Exception:  # never raise into zenoh
            log.exception("mailbox %s: callback failed", self.key)

    def _wake(self, gen: int) -> None:
        self._z.put(self._wake_key, self._token + b":%d" % gen,
                    allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _waker_loop(self) -> None:
        woken = -1  # the get already woken (it returns once it reads its wake-up)

        def waiting() -> tuple[int, float] | None:
            b = self._blocking
            return None if b is None or b[1] == float("inf") or b[0] == woken else b

        while not self._closed:
            blocking = waiting()
            if blocking is None:
                # idle until a get blocks: say so, then look again (a get that blocked
                # before it could see `_idle` is seen here; one after it kicks)
                self._kick.clear()
                self._idle = True
                if waiting() is None and not self._closed:
                    self._kick.wait()
                self._idle = False
                continue
            gen, deadline = blocking
            left = deadline - time.monotonic()
            if left > 0:
                # a kick that came late for the idle wait ends this wait once at most;
                # `close` sets the flag before it kicks. `_until` is set before the get
                # is looked at again, so a get that blocks after that look sees it and
                # kicks if it is due sooner
                self._kick.clear()
                self._until = deadline
                if waiting() == blocking and not self._closed:
                    self._kick.wait(left)
                continue
            try:
                self._wake(gen)
            except Exception:  # the session is closing
                return
            woken = gen

    def _item(self, sample: Any) -> tuple[str, bytes] | int | None:
        """(key, payload) of a sample; the generation of one of our wake-ups; None to skip."""
        if sample.kind != zenoh.SampleKind.PUT:
            return None
        payload = sample.payload.to_bytes()
        if payload.startswith(_WAKE):
            if payload.startswith(self._token):
                try:
                    return int(payload[len(self._token) + 1:])
                except ValueError:
                    return None
            return None  # another mailbox's wake-up (the token is never on the network)
        return (str(sample.key_expr), payload)

    def get(self, timeout: float | None = None) -> tuple[str, bytes] | None:
        """The next (key, payload), waiting at most `timeout` [s] (None: forever)."""
        while True:  # what is already there
            if self._extra:
                return self._extra.popleft()
            if self._closed:
                return None
            sample = self._sub.try_recv()
            if sample is None:
                break
            item = self._item(sample)
            if isinstance(item, tuple):
                return item
        if timeout == 0:
            return None
        deadline = None if timeout is None else time.monotonic() + timeout
        if timeout is not None and self._waker is None:
            self._waker = threading.Thread(target=self._waker_loop, daemon=True,
                                           name=f"mailbox-waker {self.key}")
            self._waker.start()
        self._gen += 1
        gen = self._gen
        self._blocking = (gen, deadline if deadline is not None else float("inf"))
        if deadline is not None and (self._idle or deadline < self._until):
            self._kick.set()
        try:
            while True:
                if self._extra:
                    return self._extra.popleft()
                try:
                    sample = self._sub.recv()  # in zenoh, without the GIL
                except Exception:  # the subscriber was undeclared
                    return None
                item = self._item(sample)
                if isinstance(item, tuple):
                    return item
                if item == gen and deadline is not None and time.monotonic() >= deadline:
                    return self._extra.popleft() if self._extra else None
        finally:
            self._blocking = None

    def drain(self) -> list[tuple[str, bytes]]:
        """Everything queued now, without waiting: what the further key expressions
        brought, then the first's, each oldest first."""
        return list(self.each())

    def each(self) -> Iterator[tuple[str, bytes]]:
        """`drain`'s messages one at a time, each taken off its queue as it is reached: a
        reader that is done with one lets its payload go before the next is taken."""
        while self._extra:
            yield self._extra.popleft()
        if self._closed:
            return
        while (sample := self._sub.try_recv()) is not None:
            item = self._item(sample)
            if isinstance(item, tuple):
                yield item

    def close(self) -> None:
        self._closed = True
        self._kick.set()
        subs: list[zenoh.Subscriber[Any]] = [self._sub, *self._others]
        for sub in subs:
            try:
                sub.undeclare()
            except Exception:  # the session may be closing
                pass
        if self._waker is not None:
            self._waker.join(1.0)

    def __enter__(self) -> Mailbox:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
