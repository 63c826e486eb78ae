"""`contact`: a robot driven into a wall slides along it, or stalls (Stage's robots stop)."""

from __future__ import annotations

import math

import pytest

from swarm.core.messages import Cmd
from swarm.core.settings import Settings
from swarm.core.world import load_world
from world_server.sim import WorldSim

pytestmark = pytest.mark.sim


def _into_the_wall(contact: str) -> tuple[float, int]:
    """One long iteration heading 30 degrees into the left wall: how far the robot got and
    its collisions."""
    sim = WorldSim(Settings(robots=1, dt=5.0, turn_profile="jump", contact=contact),
                   load_world("empty"))
    body = sim.robots[0].body
    body.position = (1.0, 10.0)
    body.angle = math.radians(120)
    sim.robots[0].odometry.estimate = sim.true_pose(0)
    start = sim.true_pose(0)
    sim.step({0: Cmd(t=0, robot=0, heading=start.theta)})
    end = sim.true_pose(0)
    return math.hypot(end.x - start.x, end.y - start.y), sim.robots[0].collisions


def test_a_robot_slides_along_a_wall_or_stops_at_it():
    slid, hits = _into_the_wall("slide")
    stopped, hits_stop = _into_the_wall("stop")
    assert hits >= 1 and hits_stop >= 1
    # 2.5 m commanded, the wall 1.56 m ahead: a stalled robot stays where it touched, one
    # that slides goes on along the wall
    assert stopped == pytest.approx(0.78 / math.cos(math.radians(60)), abs=0.1)
    assert slid > stopped + 0.5
