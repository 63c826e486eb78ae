"""Joining a run over a real Zenoh session: the world's reply is taken, a refusal and a
silent world end the join with a message that says what to do."""

from __future__ import annotations

import uuid

import pytest

from robot_agent.join import JoinError, ask_to_join
from swarm.core.keys import Keys
from swarm.core.messages import JoinReply, JoinRequest
from swarm.core.settings import Settings
from swarm.runtime.transport.config import zenoh_config
from swarm.runtime.transport.session import StopFlag, open_session

pytestmark = pytest.mark.net


def _world(z, keys: Keys, accepted: bool, asked: list):
    def answer(query):
        req = JoinRequest.decode(query.payload.to_bytes())
        asked.append(req.resume_tick)
        query.reply(keys.join, JoinReply(accepted=accepted, reason="" if accepted else "full",
                                         settings=Settings().to_dict(), tick=7).encode())
    return z.declare_queryable(keys.join, answer)


def test_a_join_takes_the_reply_or_says_why_not() -> None:
    with open_session(zenoh_config(mode="peer")) as z:
        for accepted in (True, False):
            keys, asked = Keys(f"join-{uuid.uuid4().hex[:8]}"), []
            world = _world(z, keys, accepted, asked)
            try:
                if accepted:
                    msg = ask_to_join(z, keys, 3, 41, 30.0, StopFlag(signals=()))
                    assert (msg.accepted, msg.tick) == (True, 7) and asked == [41]
                else:
                    with pytest.raises(JoinError, match="the world refused robot 3: full"):
                        ask_to_join(z, keys, 3, -1, 30.0, StopFlag(signals=()))
            finally:
                world.undeclare()
        silent = Keys(f"join-{uuid.uuid4().hex[:8]}")
        with pytest.raises(JoinError, match=f"no world server answered on {silent.join}"):
            ask_to_join(z, silent, 3, -1, 0.1, StopFlag(signals=()))
        stopped = StopFlag(signals=())
        stopped.set()
        with pytest.raises(JoinError, match="stopped before joining"):
            ask_to_join(z, silent, 3, -1, 30.0, stopped)
