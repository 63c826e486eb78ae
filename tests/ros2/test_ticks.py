"""The tick map of an agent on a ROS 2 robot (`swarm.ros2.ticks`) and its checkpoint file
(`swarm.ros2.checkpoint`)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.messages import Sense
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.core.wire.fields import MAX_TICK
from swarm.ros2 import checkpoint
from swarm.ros2.ticks import WALL_EPOCH_NS, Ticks

pytestmark = pytest.mark.unit
DT = 100_000_000
DAY_NS = 86_400 * 1_000_000_000
MIDNIGHT = WALL_EPOCH_NS + 700 * DAY_NS  # a UTC midnight in 2026


def test_wall_ticks_count_from_the_fixed_epoch_and_a_late_clock_shifts_them() -> None:
    t = Ticks(DT)
    now = WALL_EPOCH_NS + 7_250_000_000  # 7.25 s after the epoch
    assert t.adopt("wall", now, None) is None
    assert t.epoch_ns == WALL_EPOCH_NS and t.tick(now) == 72 and t.clock_tick(72) is None
    note = t.adopt("clock", 2_000_000_000, 73)  # a /clock at 2 s: its tick 20
    assert t.shift == 53 and t.tick(2_000_000_000) == 73 and t.clock_tick(73) == 20
    assert note is not None and "shifted by 53" in note and "from tick 73" in note
    assert t.stamp(75) == 2_200_000_000  # cmd_vel stamps stay on the robot's time
    assert t.adopt("clock", 2_500_000_000, 80) is None and t.shift == 53  # nothing changed


def test_agents_starting_either_side_of_midnight_agree_on_ticks() -> None:
    before, after = Ticks(DT), Ticks(DT)
    before.adopt("wall", MIDNIGHT - 3 * DT, None)  # its first tick on the day before
    after.adopt("wall", MIDNIGHT + 5 * DT, None)
    for robot_ns in (MIDNIGHT + 5 * DT, MIDNIGHT + 12_345 * DT + 7):
        assert before.tick(robot_ns) == after.tick(robot_ns)
    assert before.stamp(after.tick(MIDNIGHT)) == after.stamp(after.tick(MIDNIGHT)) == MIDNIGHT
    # a tick of 2059 at dt = 1 ms is still one the wire carries
    fine = Ticks(1_000_000)
    fine.adopt("wall", MIDNIGHT, None)
    assert fine.tick(WALL_EPOCH_NS + 34 * 365 * DAY_NS) <= MAX_TICK


def test_a_machine_clock_before_the_epoch_starts_at_tick_0() -> None:
    t = Ticks(DT)
    t.adopt("wall", 10 * DT + 3, None)  # a clock never set: 1970
    assert (t.tick(10 * DT + 3), t.tick(12 * DT)) == (0, 2) and t.stamp(0) == 10 * DT


def test_a_clock_before_any_tick_needs_no_shift() -> None:
    t = Ticks(DT)
    t.adopt("wall", MIDNIGHT, None)
    assert t.adopt("clock", 0, None) is None and (t.shift, t.tick(0)) == (0, 0)
    # nor does a clock ahead of the next tick due
    t = Ticks(DT)
    t.adopt("wall", WALL_EPOCH_NS + DT * 10, None)
    t.adopt("clock", DT * 500, 11)
    assert t.shift == 0 and t.tick(DT * 500) == 500


def test_ticks_refuse_a_bad_base_or_dt() -> None:
    with pytest.raises(ValueError, match="dt_ns"):
        Ticks(0)
    with pytest.raises(ValueError, match="base"):
        Ticks(DT).adopt("sundial", 0, None)


def test_a_checkpoint_holds_the_brain_and_the_agent_state(tmp_path) -> None:
    brain = RobotBrain(2, Settings(robots=3))
    brain.on_sense(Sense(t=0, robot=2, pose=(1.0, 1.0, 0.0),  # a tick run: maps not empty
                         ranges=np.full(len(brain.angles), 2.0, dtype=np.float32),
                         neighbours=(), collided=False, final=False))
    brain.decide([])
    brain.settle()
    ticks = Ticks(DT)
    ticks.adopt("wall", MIDNIGHT - 40 * DT, None)
    path = tmp_path / "r-robot-2.ckpt"
    checkpoint.write(path, brain, checkpoint.AgentState(17, ticks, {0: 12, 1: 30}))
    got, state, blob = checkpoint.read(path)
    assert (got.id, got.last_tick) == (2, 0) and blob == path.read_bytes()
    assert got.snapshot(0, keyframe=True).encode() == brain.snapshot(0, keyframe=True).encode()
    assert (state.iterations, state.ticks, state.shared) == (17, ticks, {0: 12, 1: 30})
    # resumed after midnight, it counts the ticks a fresh agent there counts
    fresh = Ticks(DT)
    fresh.adopt("wall", MIDNIGHT + 60 * DT, None)
    assert state.ticks.adopt("wall", MIDNIGHT + 60 * DT, 41) is None
    assert state.ticks.tick(MIDNIGHT + 60 * DT) == fresh.tick(MIDNIGHT + 60 * DT)
    kept = checkpoint.archive(path, blob, 40)
    assert kept.name == "r-robot-2.ckpt.resumed-40" and kept.read_bytes() == blob
    # a native agent's checkpoint (the brain alone), or a torn header: refused, named
    (tmp_path / "native.ckpt").write_bytes(brain.checkpoint())
    with pytest.raises(checkpoint.CheckpointError, match="native.ckpt: not the checkpoint"):
        checkpoint.read(tmp_path / "native.ckpt")
    (tmp_path / "torn.ckpt").write_bytes(blob[:30])
    with pytest.raises(checkpoint.CheckpointError, match="torn.ckpt"):
        checkpoint.read(tmp_path / "torn.ckpt")
