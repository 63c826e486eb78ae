"""An agent left behind skips ahead only to the tick the world confirms.

Any session can put on a sense key, and a liveliness token carries no payload, so a held
sense newer than the agent's tick is taken only once the world, asked on its `world/info`
queryable, says it is at that tick; the newer ones are forged and dropped. Only the
`secure` profile stops a process that impersonates the world itself (docs/design.md,
hostile input).

The agent's loop waits on these queries, saying nothing meanwhile: each lasts at most
`ask_timeout`, within the patience that its world and peers have with its silence.
"""

from __future__ import annotations

from typing import TypeVar

import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import Message, Progress, RunInfo, Sense
from swarm.core.settings import Settings

M = TypeVar("M", bound=Message)
ASK_TIMEOUT = 2.0  # [s] longest wait for the world's answer


def ask_timeout(s: Settings) -> float:
    """How long a query may hold the agent's loop: no longer than its share patience
    (`min(share_timeout, tick_timeout / 2)`), so that the world, which waits out a silence
    of `tick_timeout`, and its peers do not take it for gone."""
    return min(ASK_TIMEOUT, s.share_timeout, s.tick_timeout / 2)


def _ask(session: zenoh.Session, key: str, kind: type[M], timeout: float) -> M | None:
    """The first well-formed `kind` the world answers on `key` (None: none within
    `timeout` seconds)."""
    for reply in session.get(key, timeout=timeout):
        if reply.ok is not None:
            try:
                return kind.decode(reply.ok.payload.to_bytes())
            except MessageError:
                continue
    return None


def world_tick(session: zenoh.Session, keys: Keys, timeout: float = ASK_TIMEOUT) -> int | None:
    """The tick the world is at (None: no well-formed answer within `timeout` s)."""
    info = _ask(session, keys.info, RunInfo, timeout)
    return None if info is None else info.tick


def split_held(held: list[Sense], world_t: int) -> tuple[list[Sense], list[Sense], Sense | None]:
    """Held senses as (forged: newer than the world, still held: older, the one to take:
    the last that came of the world's tick, or None)."""
    forged = [m for m in held if m.t > world_t]
    older = [m for m in held if m.t < world_t]
    real = [m for m in held if m.t == world_t]
    return forged, older, real[-1] if real else None


def world_progress(session: zenoh.Session, keys: Keys,
                   timeout: float = ASK_TIMEOUT) -> Progress | None:
    """Where the world's tick stands (None: no well-formed answer within `timeout` s)."""
    return _ask(session, keys.progress, Progress, timeout)
