"""An agent left behind skips ahead only to the tick the world confirms.

Any session can put on a sense key, and a liveliness token carries no payload, so a held
sense newer than the agent's tick is taken only once the world, asked on its `world/info`
queryable, says it is at that tick; the newer ones are forged and dropped. Only the
`secure` profile stops a process that impersonates the world itself (docs/design.md,
hostile input).
"""

from __future__ import annotations

from typing import TypeVar

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import Message, Progress, RunInfo, Sense

M = TypeVar("M", bound=Message)


def _ask(session: zenoh.Session, key: str, kind: type[M]) -> M | None:
    """The first well-formed `kind` the world answers on `key` (None: none within the
    query's time)."""
    for reply in session.get(key, timeout=2.0):
        if reply.ok is not None:
            try:
                return kind.decode(reply.ok.payload.to_bytes())
            except MessageError:
                continue
    return None


def world_tick(session: zenoh.Session, keys: Keys) -> int | None:
    """The tick the world is at (None: no well-formed answer within the query's time)."""
    info = _ask(session, keys.info, RunInfo)
    return None if info is None else info.tick


def split_held(held: list[Sense], world_t: int) -> tuple[list[Sense], list[Sense], Sense | None]:
    """Held senses as (forged: newer than the world, still held: older, the one to take:
    the last that came of the world's tick, or None)."""
    forged = [m for m in held if m.t > world_t]
    older = [m for m in held if m.t < world_t]
    real = [m for m in held if m.t == world_t]
    return forged, older, real[-1] if real else None


def world_progress(session: zenoh.Session, keys: Keys) -> Progress | None:
    """Where the world's tick stands (None: no well-formed answer within the query's
    time)."""
    return _ask(session, keys.progress, Progress)
