"""Joining a run: ask the world's `join` queryable until it takes this robot, refuses it,
or stays silent past the join timeout."""

from __future__ import annotations

import logging
import time

import zenoh

from swarm.core.keys import Keys
from swarm.core.messages import PROTOCOL_VERSION, JoinReply, JoinRequest
from swarm.runtime.transport.session import StopFlag, timed_out

log = logging.getLogger("swarm.agent")


class JoinError(RuntimeError):
    """The world refused this robot or never answered."""


def ask_to_join(z: zenoh.Session, keys: Keys, robot: int, resume_tick: int,
                join_timeout: float, stop: StopFlag) -> JoinReply:
    """The world's accepting reply to robot `robot` (resuming after `resume_tick`, -1 for
    none). Raises JoinError when the world refuses it, when no world answers within
    `join_timeout` [s], or when `stop` is set first."""
    req = JoinRequest(robot=robot, protocol=PROTOCOL_VERSION, resume_tick=resume_tick).encode()
    deadline = time.monotonic() + join_timeout
    warned = False
    while not stop.is_set():
        for reply in z.get(keys.join, payload=req, timeout=2.0):
            if timed_out(reply):  # a world too busy to answer in time: ask again
                continue
            if reply.ok is None:
                assert reply.err is not None  # a reply is either ok or an error
                raise JoinError(f"the world refused robot {robot}: "
                                f"{reply.err.payload.to_bytes().decode(errors='replace')}")
            msg = JoinReply.decode(reply.ok.payload.to_bytes())
            if not msg.accepted:
                raise JoinError(f"the world refused robot {robot}: {msg.reason}")
            return msg
        if time.monotonic() > deadline:
            raise JoinError(f"no world server answered on {keys.join} within "
                            f"{join_timeout:.0f} s; is `swarm world --run-id "
                            f"{keys.run_id}` running and connected to the same router?")
        if not warned:
            log.info("robot %d: waiting for the world server of run %s", robot, keys.run_id)
            warned = True
        stop.wait(0.2)
    raise JoinError("stopped before joining")
