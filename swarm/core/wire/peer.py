"""Agent -> agent: `Share`, a robot's pose, its bearing to the peer and its changed tiles."""

from __future__ import annotations

from typing import ClassVar, Literal

from swarm.core.errors import MessageError
from swarm.core.wire.base import Message
from swarm.core.wire.fields import (
    Angle,
    Blob,
    ByteCount,
    Id,
    Pose,
    Tick,
    TickOrNone,
    TileCount,
    wire_type,
)


class Share(Message, frozen=True, kw_only=True):
    """Agent k -> agent j: k's pose in M_k, k's bearing to j and k's changed tiles, coded
    against the copy of k's map that j last decoded (`base`), or whole."""

    TYPE: ClassVar[str] = "share"
    type: Literal["share"] = wire_type("share")
    t: Tick
    sender: Id
    to: Id
    pose: Pose
    bearing: Angle  # [rad] bearing of j in k's body frame (b_kj)
    map_time: TickOrNone
    tiles: Blob  # a tile list of `swarm.core.share`
    tile_count: TileCount
    full_bytes: ByteCount  # what a whole compressed map would have cost
    seq: Tick  # the sender's share counter to this peer
    base: TickOrNone  # seq of the copy the tiles are coded against, -1: full map
    want_full: bool  # the sender could not decode the peer's last share

    def __post_init__(self) -> None:
        if self.base >= self.seq:
            raise MessageError("value", f"base {self.base} must come before seq {self.seq}")

    def origin(self) -> int:
        """The robot that sent the share."""
        return self.sender
