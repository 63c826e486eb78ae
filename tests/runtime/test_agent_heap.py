"""An agent trims its heap after a tick that shared only in a swarm past
`TRIM_ABOVE_ROBOTS`, without a network (a session that takes puts and drops them)."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.agent import Agent
from robot_agent.heap import TRIM_ABOVE_ROBOTS
from swarm.core.messages import Sense
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from tests.runtime.test_resync import SilentSession

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("robots, trims", [(TRIM_ABOVE_ROBOTS, 0), (TRIM_ABOVE_ROBOTS + 1, 1)])
def test_a_tick_that_shared_trims_the_heap_only_past_the_threshold(robots, trims):
    agent = Agent(SilentSession(), 0, "r")  # type: ignore[arg-type]
    agent.brain = RobotBrain(0, Settings(robots=robots))
    calls = []
    agent.trim_heap = lambda: calls.append(1)
    sense = Sense(t=1, robot=0, pose=(1.0, 1.0, 0.0),
                  ranges=np.full(len(agent.brain.angles), 2.0, dtype=np.float32),
                  neighbours=(), collided=False, final=False, share_to=(1,))
    agent._start(sense)
    agent.current_out = [("r/robot/0/share/1", sense)]  # as if a share had gone out
    agent._finish([])
    assert len(calls) == trims
