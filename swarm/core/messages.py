"""Wire messages: frozen `msgspec.Struct`s with `encode() -> bytes` and `decode(bytes)`.

Every payload is a msgpack map with a `v` (protocol version) and a `type` field, then the
message's fields. Each field's type, bounds and length limit are declared once, with the
field (`swarm.core.wire`); `decode` checks them all and raises `MessageError` with a short
reason code on any refusal. This module gathers the message types of every concept.
"""

from __future__ import annotations

from swarm.core.errors import MessageError
from swarm.core.settings import MAX_ROBOTS
from swarm.core.wire.base import Message, head_type
from swarm.core.wire.control import (
    FAULT_STEPS,
    FaultStep,
    JoinReply,
    JoinRequest,
    Progress,
    RunInfo,
)
from swarm.core.wire.fields import MAX_MESSAGE_BYTES, PROTOCOL_VERSION
from swarm.core.wire.peer import Share
from swarm.core.wire.record import Event, MapSnapshot, RobotTruth, Status, Truth
from swarm.core.wire.tick import Busy, Cmd, Neighbour, Scan, Sense

__all__ = [
    "FAULT_STEPS", "MAX_MESSAGE_BYTES", "MAX_ROBOTS", "MESSAGE_TYPES", "PROTOCOL_VERSION",
    "Busy", "Cmd", "Event", "FaultStep", "JoinReply", "JoinRequest", "MapSnapshot",
    "Message", "MessageError", "Neighbour", "Progress", "RobotTruth", "RunInfo", "Scan",
    "Sense", "Share",
    "Status", "Truth", "decode_any",
]

MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls for cls in (JoinRequest, JoinReply, Sense, Cmd, Share,
                              MapSnapshot, Status, Busy, Truth, Event, RunInfo, FaultStep,
                              Progress)
}
"""Every message class by its `type`, for tools that read any message."""


def decode_any(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> Message:
    """Decode a message of any type (for tools that read logs)."""
    kind = head_type(data)
    cls = MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError("wrong-type", f"unknown message type {kind!r}")
    return cls.decode(data, max_bytes=max_bytes)
