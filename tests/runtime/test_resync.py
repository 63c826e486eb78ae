"""The agent's queries to the world (`robot_agent.resync`) hold its loop no longer than the
patience that the world and its peers have with its silence, without a network: a session
that records each query and never answers."""

from __future__ import annotations

import time

import numpy as np
import pytest

from robot_agent.agent import Agent
from robot_agent.resync import ASK_TIMEOUT, ask_timeout, world_progress, world_tick
from swarm.core.keys import Keys
from swarm.core.messages import Sense
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings

pytestmark = pytest.mark.unit


class _Publisher:
    def put(self, payload: bytes) -> None:
        pass


class SilentSession:
    """A session whose queries time out unanswered; it keeps each query's key and timeout."""

    def __init__(self) -> None:
        self.asked: list[tuple[str, float]] = []

    def get(self, key: str, timeout: float) -> list:
        self.asked.append((key, timeout))
        return []

    def declare_publisher(self, key: str, **kw) -> _Publisher:
        return _Publisher()

    def put(self, key: str, payload: bytes, **kw) -> None:
        pass


@pytest.mark.parametrize("changes, want", [
    ({}, ASK_TIMEOUT),  # the defaults' patience (15 s) is longer
    ({"tick_timeout": 1.0}, 0.5),
    ({"share_timeout": 0.3}, 0.3),
])
def test_the_query_lasts_no_longer_than_the_patience(changes, want):
    s = Settings(**changes)
    assert ask_timeout(s) == want
    z, keys = SilentSession(), Keys("r")
    assert world_progress(z, keys, ask_timeout(s)) is None
    assert world_tick(z, keys, ask_timeout(s)) is None
    assert z.asked == [(keys.progress, want), (keys.info, want)]


def test_an_agent_waiting_for_a_share_asks_the_world_within_its_patience():
    z = SilentSession()
    agent = Agent(z, 0, "r")  # type: ignore[arg-type]
    agent.brain = RobotBrain(0, Settings(robots=2, tick_timeout=1.0))  # patience 0.5 s
    agent.current = Sense(t=5, robot=0, pose=(1.0, 1.0, 0.0),
                          ranges=np.full(len(agent.brain.angles), 2.0, dtype=np.float32),
                          neighbours=(), collided=False, final=False, await_from=(1,))
    agent.share_wait.began = time.monotonic() - 2.0  # silent past the patience: it asks

    class Alive:
        def alive(self) -> frozenset[str]:
            return frozenset({"robot/1", "world"})

    assert agent._ready(Alive()) is None  # type: ignore[arg-type]
    assert z.asked == [(agent.keys.progress, 0.5)]
