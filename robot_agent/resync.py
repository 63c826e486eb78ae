"""An agent left behind skips ahead only to the tick the world confirms.

Any session can put on a sense key, and a liveliness token carries no payload, so a held
sense newer than the agent's tick is taken only once the world, asked on its `world/info`
queryable, says it is at that tick; the newer ones are forged and dropped. Only the
`secure` profile stops a process that impersonates the world itself (docs/design.md,
hostile input).
"""

from __future__ import annotations

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import Progress, RunInfo, Sense


def world_tick(session: zenoh.Session, keys: Keys) -> int | None:
    """The tick the world is at (None: no well-formed answer within the query's time)."""
    for reply in session.get(keys.info, timeout=2.0):
        if reply.ok is not None:
            try:
                return RunInfo.decode(reply.ok.payload.to_bytes()).tick
            except MessageError:
                continue
    return None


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
    for reply in session.get(keys.progress, timeout=2.0):
        if reply.ok is not None:
            try:
                return Progress.decode(reply.ok.payload.to_bytes())
            except MessageError:
                continue
    return None
