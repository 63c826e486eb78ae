"""The types of the wire's fields, each with its bounds and length limit written once.

A field declared with one of these is checked by msgspec as it is decoded; a value out of
its bounds is refused with the reason `value`, one too long with `oversized`, one of the
wrong kind with `type` (`swarm.core.wire.refusals`).
"""

from __future__ import annotations

import sys
from typing import Annotated, Any

import msgspec
from msgspec import Meta

from swarm.core.settings import MAX_ROBOTS

PROTOCOL_VERSION = 2  # the wire protocol: the share plan rides in `sense`
MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # the largest payload any decoder reads
MAX_TICK = 1 << 40  # far beyond any run; bounds ticks and counts of bytes
MAX_LINKS = MAX_ROBOTS * (MAX_ROBOTS - 1) // 2  # every pair of robots in radio range

Id = Annotated[int, Meta(ge=0, le=MAX_ROBOTS - 1)]
"""A robot's id: one of the run's robots (the ids in the keys are the same)."""
IdOrNone = Annotated[int, Meta(ge=-1, le=MAX_ROBOTS - 1)]
"""A robot's id, or -1 where a message is about no robot."""
IdOrProcess = Annotated[int, Meta(ge=-3, le=MAX_ROBOTS - 1)]
"""A robot's id, or the process a planned fault falls on: -1 the router, -2 the
recorder, -3 the world."""
RobotCount = Annotated[int, Meta(ge=0, le=MAX_ROBOTS)]
"""A number of robots (of peers waited for, shares merged...)."""
Ids = Annotated[tuple[Id, ...], Meta(max_length=MAX_ROBOTS)]
"""A set of robot ids, as a list (`Sense` refuses one that repeats an id)."""
Tick = Annotated[int, Meta(ge=0, le=MAX_TICK)]
"""A tick of the run's clock."""
TickOrNone = Annotated[int, Meta(ge=-1, le=MAX_TICK)]
"""A tick, or -1 for none yet (a map no scan has touched, no checkpoint...)."""
ByteCount = Annotated[int, Meta(ge=0, le=MAX_TICK)]
"""A number of bytes."""
TileCount = Annotated[int, Meta(ge=0, le=1 << 30)]
"""A number of map tiles."""
Coord = Annotated[float, Meta(ge=-1e6, le=1e6)]
"""A position [m] in a map frame; a NaN or an infinity is out of bounds."""
Angle = Annotated[float, Meta(ge=-10.0, le=10.0)]
"""An angle [rad], wrapped or a little beyond (a NaN is out of bounds)."""
Range = Annotated[float, Meta(ge=0.0, le=1e6)]
"""A distance [m]."""
Finite = Annotated[float, Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
"""Any finite number: the bounds only keep NaN and the infinities out."""
Pose = tuple[Coord, Coord, Angle]
"""(x, y, theta) in a robot's own map frame."""
Name = Annotated[str, Meta(max_length=64)]
"""A short name: a run id, an event's kind or source."""
Text = Annotated[str, Meta(max_length=4096)]
"""A line of text for people (a reason, a detail)."""
Blob = Annotated[bytes, Meta(max_length=MAX_MESSAGE_BYTES)]
"""Opaque bytes, such as a tile list of `swarm.core.snapshot`."""
Settings = dict[str, Any]
"""A run's settings, as `Settings.to_dict()` gives them."""


def wire_type(name: str) -> Any:
    """The default of a message's `type` field: `name`, on the wire whatever the class's
    `omit_defaults` (msgspec leaves a field off only when its factory is a builtin one)."""
    return msgspec.field(default_factory=lambda: name)
