"""World <-> agent, every tick: the world's `Sense`, the agent's `Cmd`, and `Busy` while a
tick's shares keep the agent at work."""

from __future__ import annotations

import functools
from typing import Annotated, ClassVar, Literal

import msgspec
import numpy as np
from msgspec import UNSET, Meta, UnsetType

from swarm.core.errors import MessageError
from swarm.core.settings import MAX_ROBOTS
from swarm.core.wire.base import Message, dec_hook, read
from swarm.core.wire.fields import (
    MAX_MESSAGE_BYTES,
    Angle,
    Id,
    Ids,
    Pose,
    Range,
    RobotCount,
    Tick,
    wire_type,
)

MAX_SWEEP = 10_000
"""The most scans a sense's sweep may hold (an iteration of 1000 s at the laser's 0.1 s)."""


class Neighbour(msgspec.Struct, frozen=True, array_like=True,
                forbid_unknown_fields=True):
    """A robot in radio range of the sensing one, on the wire as [id, range, bearing]."""

    robot: Id
    range: Range  # [m]
    bearing: Angle  # [rad] in the sensing robot's body frame


class Scan(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True):
    """A laser scan the world took while the robot held its last command, on the wire as
    [pose, ranges]: the odometry pose in M_k at that moment and the ranges."""

    pose: Pose
    ranges: np.ndarray  # float32 [m], as a sense's

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        assert isinstance(other, Scan)
        return self.pose == other.pose and np.array_equal(self.ranges, other.ranges)

    __hash__ = None  # type: ignore[assignment]  # an array and equality by value


class Sense(Message, frozen=True, kw_only=True):
    """World -> agent k at tick t: odometry pose in M_k, laser, neighbours, contact, and
    this tick's share plan (Algorithm 1, kept by the world for the whole swarm): the peers
    k sends a share to (`share_to`) and the peers whose shares k waits for (`await_from`).
    `sweep`: the scans taken along the last iteration's command when it lasts longer than
    the laser's period, oldest first; left off the wire when there are none, so that a
    sense of an iteration of one scan is protocol 2's sense, byte for byte."""

    TYPE: ClassVar[str] = "sense"
    type: Literal["sense"] = wire_type("sense")
    t: Tick
    robot: Id
    pose: Pose
    ranges: np.ndarray  # float32 [m], on the wire as bytes (`ranges_from_wire`)
    neighbours: Annotated[tuple[Neighbour, ...], Meta(max_length=MAX_ROBOTS)]
    collided: bool
    final: bool  # the last tick of the run
    share_to: Ids = ()
    await_from: Ids = ()
    sweep: Annotated[tuple[Scan, ...], Meta(max_length=MAX_SWEEP)] | UnsetType = UNSET

    def __post_init__(self) -> None:
        for name, ids in (("share_to", self.share_to), ("await_from", self.await_from)):
            if len(ids) > 1 and len(set(ids)) != len(ids):
                raise MessageError("value", f"{name} repeats an id")

    def __eq__(self, other: object) -> bool:
        """Field by field, the ranges by value (numpy's `==` gives an array)."""
        if type(other) is not type(self):
            return NotImplemented
        assert isinstance(other, Sense)
        return (np.array_equal(self.ranges, other.ranges)
                and all(getattr(self, f) == getattr(other, f) for f in self.__struct_fields__
                        if f != "ranges"))

    __hash__ = None  # type: ignore[assignment]  # an array and equality by value

    def swept(self) -> tuple[Scan, ...]:
        """The sweep's scans (none when the sense has no `sweep`)."""
        return () if isinstance(self.sweep, UnsetType) else self.sweep

    @classmethod
    def decode_scan(cls, data: bytes, max_bytes: int = MAX_MESSAGE_BYTES
                    ) -> tuple[int, int, tuple[float, float, float], np.ndarray]:
        """(t, robot, pose, ranges) of a sense, each checked as `decode` checks it, the
        other fields left unread: what the log's views need, for a fraction of the cost of
        the neighbours' checks at many robots."""
        scan = read(cls, _scan_decoder(), data, max_bytes)
        return scan.t, scan.robot, scan.pose, scan.ranges

    def neighbour(self, j: int) -> Neighbour | None:
        """The neighbour entry of robot j, None when j is out of range."""
        for n in self.neighbours:
            if n.robot == j:
                return n
        return None


@functools.cache
def _scan_decoder() -> msgspec.msgpack.Decoder:
    """Reads a sense's t, robot, pose and ranges, declared as `Sense` declares them."""
    fields = {f.name: f.type for f in msgspec.structs.fields(Sense)}
    scan = msgspec.defstruct("SenseScan", [(name, fields[name]) for name in
                                           ("t", "robot", "pose", "ranges")], frozen=True)
    return msgspec.msgpack.Decoder(scan, dec_hook=dec_hook)


class Cmd(Message, frozen=True, kw_only=True, omit_defaults=True):
    """Agent k -> world: the heading (in M_k) to drive at during tick t, or stand still.
    `still` is on the wire only when true, so a cmd that drives is protocol 2's cmd, byte
    for byte."""

    TYPE: ClassVar[str] = "cmd"
    type: Literal["cmd"] = wire_type("cmd")
    t: Tick
    robot: Id
    heading: Angle  # [rad] in the robot's own map frame
    still: bool = False  # stand still this tick (a merge's cost, `merge_cost_*`)

    def origin(self) -> int:
        """The robot whose cmd this is."""
        return self.robot


class Busy(Message, frozen=True, kw_only=True):
    """Agent k -> world: tick t is still being worked on, `done` of its `of` steps made
    (the shares due that came in, or the merges of them).
    The world waits for a robot that says so rather than skipping it (`tick_timeout`
    bounds the silence between two of these, not the tick)."""

    TYPE: ClassVar[str] = "busy"
    type: Literal["busy"] = wire_type("busy")
    t: Tick
    robot: Id
    done: RobotCount
    of: RobotCount

    def origin(self) -> int:
        """The robot that is busy."""
        return self.robot
