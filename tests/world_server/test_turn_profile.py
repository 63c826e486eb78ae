"""The world's side of a cmd: a turn (`turn_profile`) or standing still (world_server/sim.py)."""

from __future__ import annotations

import math

import pytest

from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.messages import Cmd
from swarm.core.settings import Settings
from swarm.core.world import load_world
from world_server.sim import WorldSim

pytestmark = pytest.mark.sim

S = Settings()


def test_arc_turn_profile_spreads_the_turn_over_the_iteration():
    def one_turn(profile: str) -> tuple[Pose2D, Pose2D]:
        sim = WorldSim(S.replace(robots=1, turn_profile=profile), load_world("empty"))
        start = sim.true_pose(0)
        own = sim.robots[0].odometry.estimate.theta  # the cmd is in the robot's own frame
        sim.step({0: Cmd(t=0, robot=0, heading=own + 0.8)})
        return start, sim.true_pose(0)

    start, jump = one_turn("jump")
    _, arc = one_turn("arc")
    assert jump.theta == pytest.approx(wrap_angle(start.theta + 0.8))
    assert arc.theta == pytest.approx(jump.theta)
    step = S.speed * S.dt
    # a jump drives straight along the new heading; an arc's chord bisects the turn
    chord_jump = math.atan2(jump.y - start.y, jump.x - start.x)
    chord_arc = math.atan2(arc.y - start.y, arc.x - start.x)
    assert wrap_angle(chord_jump - start.theta) == pytest.approx(0.8, abs=1e-6)
    assert wrap_angle(chord_arc - start.theta) == pytest.approx(0.4, abs=1e-3)
    assert math.hypot(jump.x - start.x, jump.y - start.y) == pytest.approx(step, rel=1e-6)


def test_a_still_cmd_leaves_the_robot_where_it_is():
    """`Cmd.still` (a merge's cost): no move and no turn, whatever the heading says."""
    sim = WorldSim(S.replace(robots=2), load_world("empty"))
    before = [sim.true_pose(k) for k in (0, 1)]
    own = [sim.robots[k].odometry.estimate.theta for k in (0, 1)]
    sim.step({0: Cmd(t=0, robot=0, heading=own[0] + 0.5, still=True),
              1: Cmd(t=0, robot=1, heading=own[1])})
    assert sim.true_pose(0) == before[0]
    moved = sim.true_pose(1)
    assert math.hypot(moved.x - before[1].x, moved.y - before[1].y) == pytest.approx(
        S.speed * S.dt, rel=1e-6)
