"""Zenoh sessions that always close, signal handling that lets them, and publishers.

A process exiting with an open session can hang, so SIGINT and SIGTERM only set a flag; anything
that must arrive is put with `CongestionControl.BLOCK`.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import zenoh

from swarm.runtime.transport.config import open_error


@contextmanager
def open_session(conf: zenoh.Config) -> Iterator[zenoh.Session]:
    """A Zenoh session that is closed however the block ends.

    Raises:
        TransportError: when the session cannot open (router down, port taken...).
    """
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        raise open_error(conf, e) from e
    try:
        yield session
    finally:
        session.close()


def timed_out(reply: zenoh.Reply) -> bool:
    """Whether an error reply is zenoh's own end of a query that got no final answer
    within its timeout (a busy replier), not the replier's refusal: ask again."""
    return reply.err is not None and reply.err.payload.to_bytes() == b"Timeout"


class StopFlag:
    """SIGINT/SIGTERM set a flag that the main loop polls; nothing exits from the handler.

    So the main loop leaves its `with open_session(...)` block normally and the session is
    closed (a process exiting with an open session can hang). Outside the main thread
    no handler can be installed and the flag is only set by `.set()`.
    """

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self._event = threading.Event()
        self._previous: dict[int, Any] = {}
        self.signum: int | None = None
        if threading.current_thread() is threading.main_thread():
            for sig in signals:
                self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: object) -> None:
        self.signum = signum
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until stopped or `timeout` [s] passes; True when stopped."""
        return self._event.wait(timeout)

    def set(self) -> None:
        self._event.set()

    def restore(self) -> None:
        """Put back the signal handlers that were there before."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def __enter__(self) -> StopFlag:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.restore()


def publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher whose messages are not dropped: reliable, congestion control BLOCK."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def put(session: zenoh.Session, key: str, payload: bytes) -> None:
    """A one-off put that is not dropped (congestion control BLOCK)."""
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


class Publishers:
    """Declared publishers (as `publisher`), one per key, made on first use: for the keys
    a process puts on every tick. A declared publisher's put skips resolving the key
    each time, a good part of a small put's cost."""

    def __init__(self, session: zenoh.Session) -> None:
        self.z = session
        self._pubs: dict[str, zenoh.Publisher] = {}

    def put(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = publisher(self.z, key)
        pub.put(payload)

    def close(self) -> None:
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:  # the session may be closing
                pass
        self._pubs.clear()
