"""Joining a run, asking for its settings, and the steps of a planned fault."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from msgspec import Meta

from swarm.core.errors import MessageError
from swarm.core.wire.base import Message
from swarm.core.wire.fields import (
    Id,
    IdOrProcess,
    Ids,
    Name,
    Settings,
    Text,
    Tick,
    TickOrNone,
    wire_type,
)


class JoinRequest(Message, frozen=True, kw_only=True):
    """Agent -> world: robot k asks to take part in the run."""

    TYPE: ClassVar[str] = "join"
    type: Literal["join"] = wire_type("join")
    robot: Id
    protocol: Annotated[int, Meta(ge=0, le=1 << 16)]
    resume_tick: TickOrNone = -1  # tick of the checkpoint the agent resumes from, -1 fresh

    def origin(self) -> int:
        """The robot asking to join."""
        return self.robot


class JoinReply(Message, frozen=True, kw_only=True):
    """World -> agent: accepted or not, the run's settings and the next tick."""

    TYPE: ClassVar[str] = "join-reply"
    type: Literal["join-reply"] = wire_type("join-reply")
    accepted: bool
    reason: Text
    settings: Settings
    tick: Tick


class RunInfo(Message, frozen=True, kw_only=True):
    """World -> anyone asking `world/info`: the run's settings and world file."""

    TYPE: ClassVar[str] = "run-info"
    type: Literal["run-info"] = wire_type("run-info")
    run_id: Name
    settings: Settings
    world: Annotated[str, Meta(max_length=1 << 20)]  # the world file's TOML text
    tick: Tick


class Progress(Message, frozen=True, kw_only=True):
    """World -> an agent asking `world/progress`: where tick t stands. `done`: the robots
    whose cmd for t is in (so their shares of t were put before it); `waiting`: the robots
    the world still waits for (alive, and not silent past `tick_timeout`)."""

    TYPE: ClassVar[str] = "progress"
    type: Literal["progress"] = wire_type("progress")
    t: Tick
    done: Ids = ()
    waiting: Ids = ()


FAULT_STEPS = ("hold", "resume", "kill", "restart", "freeze", "thaw", "receipt")
"""Every `FaultStep.action`."""


class FaultStep(Message, frozen=True, kw_only=True):
    """One step of a planned fault bound to the clock (DESIGN section 7), as a query and
    its reply. World -> agent `robot/<k>/hold`: `hold` t, reply once tick t is done (cmd
    out, snapshot and status put, a due checkpoint on disk), `value` = the tick of the
    checkpoint on disk, `logged` = the tick of its last snapshot and status; `resume` t,
    take sense t next (after a freeze). World -> launcher `launcher/fault`: kill, restart,
    freeze or thaw robot k's process, reply once done. World -> recorder
    `recorder/receipt`: `ok` once it has received robot k's status of tick t."""

    TYPE: ClassVar[str] = "fault-step"
    REFUSED_AS: ClassVar[dict[str, str]] = {"action": "value"}  # not one of FAULT_STEPS
    type: Literal["fault-step"] = wire_type("fault-step")
    t: TickOrNone
    robot: IdOrProcess  # <0: a process's fault on `launcher/fault` (-1 router, -2 recorder, -3 world)
    action: Name  # one of FAULT_STEPS
    ok: bool = True
    value: TickOrNone = -1
    logged: TickOrNone = -1
    detail: Text = ""

    def __post_init__(self) -> None:
        if self.action not in FAULT_STEPS:
            raise MessageError("value", f"action {self.action!r} not one of {FAULT_STEPS}")
