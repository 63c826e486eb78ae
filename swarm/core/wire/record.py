"""What the recorder logs besides the tick's traffic: agents' map snapshots and counters,
the world's ground truth, and every process's events."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, ClassVar, Literal

import msgspec
from msgspec import Meta

from swarm.core.settings import MAX_ROBOTS
from swarm.core.wire.base import Message
from swarm.core.wire.fields import (
    MAX_LINKS,
    Blob,
    Finite,
    Id,
    IdOrNone,
    Name,
    Pose,
    Text,
    Tick,
    TickOrNone,
    TileCount,
    wire_type,
)


class MapSnapshot(Message, frozen=True, kw_only=True):
    """Agent k -> recorder: tiles changed since the last snapshot (all of them on a keyframe)."""

    TYPE: ClassVar[str] = "map"
    type: Literal["map"] = wire_type("map")
    t: Tick
    robot: Id
    keyframe: bool
    pose: Pose
    map_time: TickOrNone
    tiles: Blob
    tile_count: TileCount

    def origin(self) -> int:
        """The robot whose map this is."""
        return self.robot


CounterName = Annotated[str, Meta(max_length=128)]
"""The name of a status counter (`rejected.shape`, `integrations`...)."""
Counter = Annotated[int, Meta(ge=0, le=1 << 62)] | Finite
"""A status counter's value: a count, or a measured figure (any finite number)."""


class Status(Message, frozen=True, kw_only=True):
    """Agent k -> all: counters (integrations, bytes, rejected messages by reason...)."""

    TYPE: ClassVar[str] = "status"
    REFUSED_AS: ClassVar[dict[str, str]] = {"counters": "shape"}  # not a map of <= 256
    type: Literal["status"] = wire_type("status")
    t: Tick
    robot: Id
    counters: Annotated[Mapping[CounterName, Counter], Meta(max_length=256)]

    def origin(self) -> int:
        """The robot whose counters these are."""
        return self.robot


class RobotTruth(msgspec.Struct, frozen=True, array_like=True,
                 forbid_unknown_fields=True):
    """One robot in a `Truth`, on the wire as [id, x, y, theta, alive, sector, collided]:
    its true pose in W, whether it is alive, the sector it is in (-1: none), and whether it
    touched something this tick."""

    robot: Id
    x: Finite
    y: Finite
    theta: Finite
    alive: bool
    sector: Annotated[int, Meta(ge=-1, le=1 << 20)]
    collided: bool


Start = tuple[Id, Finite, Finite, Finite]
"""Where a robot started: (id, x, y, theta) in W, the origin of its map M_k."""
Link = tuple[Id, Id]
"""Two robots in radio range of each other."""


class Truth(Message, frozen=True, kw_only=True):
    """World -> recorder at tick t: ground truth of every robot and the radio links."""

    TYPE: ClassVar[str] = "truth"
    type: Literal["truth"] = wire_type("truth")
    t: Tick
    robots: Annotated[tuple[RobotTruth, ...], Meta(max_length=MAX_ROBOTS)]
    starts: Annotated[tuple[Start, ...], Meta(max_length=MAX_ROBOTS)]
    links: Annotated[tuple[Link, ...], Meta(max_length=MAX_LINKS)]


class Event(Message, frozen=True, kw_only=True):
    """Any process -> recorder: joins, leaves, deaths, restarts, rejected input, the end."""

    TYPE: ClassVar[str] = "event"
    type: Literal["event"] = wire_type("event")
    t: Tick
    kind: Name
    robot: IdOrNone  # -1 when not about one robot
    source: Name  # "world", "robot/3", "recorder", ...
    reason: Annotated[str, Meta(max_length=128)]
    text: Text
