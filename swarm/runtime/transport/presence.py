"""Who is up: liveliness tokens of a run's processes, watched with history."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

log = logging.getLogger(__name__)


def _prefix(prefix: str) -> str:
    return prefix if prefix.endswith("/") else prefix + "/"


def declare_token(session: zenoh.Session, prefix: str, suffix: str) -> zenoh.LivelinessToken:
    """Announce `<prefix>alive/<suffix>` (e.g. `robot/3`) until undeclared or the process dies."""
    return session.liveliness().declare_token(f"{_prefix(prefix)}alive/{suffix}")


class Presence:
    """Who is alive under `<prefix>alive/**`, kept up to date by liveliness tokens.

    Suffixes are what follows `alive/`: `robot/3`, `world`, `recorder`. The optional
    `on_join` / `on_leave` run on zenoh's callback thread; an exception in them is logged.
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        *,
        on_join: Callable[[str], Any] | None = None,
        on_leave: Callable[[str], Any] | None = None,
    ) -> None:
        self._base = f"{_prefix(prefix)}alive/"
        self._on_join = on_join
        self._on_leave = on_leave
        self._alive: set[str] = set()
        self._cond = threading.Condition()
        self._sub = session.liveliness().declare_subscriber(
            self._base + "**", self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self._base):
            return
        suffix = key[len(self._base):]
        joined = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            changed = (suffix not in self._alive) if joined else (suffix in self._alive)
            if joined:
                self._alive.add(suffix)
            else:
                self._alive.discard(suffix)
            self._cond.notify_all()
        hook = self._on_join if joined else self._on_leave
        if changed and hook is not None:
            try:
                hook(suffix)
            except Exception:
                log.exception("presence callback failed for %s", suffix)

    def alive(self) -> frozenset[str]:
        with self._cond:
            return frozenset(self._alive)

    def is_alive(self, suffix: str) -> bool:
        with self._cond:
            return suffix in self._alive

    def wait_for(self, suffix: str, timeout: float | None = None) -> bool:
        """Block until `suffix` is alive or `timeout` [s] passes; True if alive."""
        with self._cond:
            return self._cond.wait_for(lambda: suffix in self._alive, timeout)

    def wait_gone(self, suffix: str, timeout: float | None = None) -> bool:
        """Block until `suffix` is not alive or `timeout` [s] passes; True if gone."""
        with self._cond:
            return self._cond.wait_for(lambda: suffix not in self._alive, timeout)

    def close(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> Presence:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
