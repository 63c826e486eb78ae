"""The laser samples at most 0.1 s of simulated time apart: an iteration longer than that
scans along the held command too, and the next sense's `sweep` carries those scans to the
agent's map (world_server/sim.py, swarm/core/wire/tick.py, swarm/core/robot.py)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.maps import beam_angles
from swarm.core.messages import Cmd, Scan, Sense
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.core.wire.tick import MAX_SWEEP
from swarm.core.world import load_world, ray_cast
from world_server.sim import WorldSim, laser_scans

pytestmark = pytest.mark.sim


def _sim(dt: float, robots: int = 1, **kw) -> WorldSim:
    """Robots in the empty world, robot 0 heading east (+x) at 6 m from its east wall."""
    sim = WorldSim(Settings(robots=robots, dt=dt, noise=False, **kw), load_world("empty"))
    body = sim.robots[0].body
    body.position, body.angle = (24.0, 10.0), 0.0
    sim.space.reindex_shapes_for_body(body)
    sim._poses = None
    sim.robots[0].odometry.update(sim.true_pose(0))
    return sim


def _ahead(sim: WorldSim, k: int = 0) -> Cmd:
    """A command that holds robot k's odometry heading."""
    return Cmd(t=sim.t, robot=k, heading=sim.robots[k].odometry.estimate.theta)


def test_scans_per_iteration():
    assert [laser_scans(dt) for dt in (0.05, 0.1, 0.15, 0.5, 5.4)] == [1, 1, 2, 5, 54]


def test_an_iteration_of_one_scan_sends_no_sweep_and_the_bytes_of_before():
    sim = _sim(0.1)
    sim.step({0: _ahead(sim)})
    sense = sim.sense_all()[0]
    assert sense.swept() == ()
    assert "sweep" not in msgspec.msgpack.decode(sense.encode())
    assert Sense.decode(sense.encode()) == sense


def test_a_long_iteration_scans_along_the_command_every_tenth_of_a_second():
    sim = _sim(0.5)
    start = sim.robots[0].start
    before = sim.sense_all()[0]
    sim.step({0: _ahead(sim)})
    sense = Sense.decode(sim.sense_all()[0].encode())
    sweep = sense.swept()
    assert len(sweep) == 4
    # driving straight at 0.5 m/s: 5 cm between scans, from the last sense's pose to this
    # one's, in the robot's own frame (odometry is exact with noise off)
    xy = np.array([before.pose[:2], *(sc.pose[:2] for sc in sweep), sense.pose[:2]])
    assert np.allclose(np.hypot(*np.diff(xy, axis=0).T), 0.05, atol=1e-3)
    assert np.allclose(np.hypot(*(xy - xy[0]).T), 0.05 * np.arange(6), atol=1e-3)
    assert all(sc.pose[2] == pytest.approx(before.pose[2]) for sc in sweep)
    angles = beam_angles(sim.settings)
    for sc in sweep:  # each scan is the laser's from the true pose it was taken at
        true = start * Pose2D(*sc.pose)
        expect = ray_cast(sim.walls, np.tile([true.x, true.y], (angles.size, 1)),
                          true.theta + angles, sim.settings.laser_range)
        assert np.allclose(sc.ranges, expect, atol=1e-4)
    assert not np.array_equal(sweep[0].ranges, sweep[-1].ranges)
    # the step after takes a sweep of its own (the last one's is not sent again)
    sim.step({0: _ahead(sim)})
    again = sim.sense_all()[0].swept()
    assert len(again) == 4 and again[0].pose[0] > sense.pose[0]


def test_only_robots_holding_a_command_sweep():
    sim = _sim(0.5, robots=3)
    sim.set_alive(2, False)
    cmds = {0: _ahead(sim), 2: _ahead(sim, 2)}  # robot 1 is late, robot 2 dead
    sim.step(cmds)
    senses = sim.sense_all()
    assert len(senses[0].swept()) == 4 and senses[1].swept() == () and 2 not in senses
    still = Cmd(t=sim.t, robot=1, heading=0.0, still=True)  # a merge's cost holds it still
    sim.step({1: still})
    senses = sim.sense_all()
    assert senses[0].swept() == () and len(senses[1].swept()) == 4
    assert len({sc.pose for sc in senses[1].swept()}) == 1


def test_a_resumed_world_sends_the_same_sweep():
    a = _sim(0.5, robots=2, turn_profile="arc")
    a.step({0: Cmd(t=0, robot=0, heading=0.8), 1: _ahead(a, 1)})
    blob = a.checkpoint()
    b = WorldSim(a.settings, a.world)
    b.restore(blob)
    assert b.sense_all() == a.sense_all()
    assert len(a.sense_all()[0].swept()) == 4
    # a world of one scan per iteration keeps no sweep in its checkpoint
    c = _sim(0.1)
    c.step({0: _ahead(c)})
    assert b"sweeps" not in c.checkpoint()


def test_the_sweep_is_refused_as_the_ranges_are():
    sim = _sim(0.5)
    sim.step({0: _ahead(sim)})
    wire = msgspec.msgpack.decode(sim.sense_all()[0].encode())
    wire["sweep"][1][1] = np.array([1.0, math.nan], dtype="<f4").tobytes()
    with pytest.raises(MessageError) as err:
        Sense.decode(msgspec.msgpack.encode(wire))
    assert err.value.reason == "value"
    wire["sweep"] = [wire["sweep"][0]] * (MAX_SWEEP + 1)
    with pytest.raises(MessageError) as err:
        Sense.decode(msgspec.msgpack.encode(wire))
    assert err.value.reason == "oversized"


def _brain_map(senses: list[Sense], *, steer_first: bool) -> RobotBrain:
    s = Settings(robots=1, noise=False, integration=False)
    brain = RobotBrain(0, s)
    for sense in senses:
        if steer_first:
            brain.steer_first(sense)
            brain.settle()
        else:
            brain.on_sense(sense)
            brain.on_shares([])
    return brain


def test_the_agent_maps_every_scan_of_the_sweep_with_its_pose():
    s = Settings(robots=1)
    rng = np.random.default_rng(0)
    n = s.laser_beams

    def sense(t: int, x: float, sweep: tuple[Scan, ...] = ()) -> Sense:
        return Sense(t=t, robot=0, pose=(x, 0.0, 0.0),
                     ranges=rng.uniform(0.5, 8, n).astype(np.float32), neighbours=(),
                     collided=False, final=False, **({"sweep": sweep} if sweep else {}))

    first = sense(0, 0.0)
    scans = tuple(Scan(pose=(0.5 * i, 0.0, 0.0), ranges=rng.uniform(0.5, 8, n).astype(np.float32))
                  for i in (1, 2, 3))
    second = sense(1, 2.0, scans)
    # the sweep's scans, mapped as senses of their own, give the same occupancy and trace
    alone = [first, *(Sense(t=1, robot=0, pose=sc.pose, ranges=sc.ranges, neighbours=(),
                            collided=False, final=False) for sc in scans),
             Sense(t=1, robot=0, pose=second.pose, ranges=second.ranges, neighbours=(),
                   collided=False, final=False)]
    with_sweep = _brain_map([first, second], steer_first=False).map.snapshot()
    as_senses = _brain_map(alone, steer_first=False).map.snapshot()
    for layer in ("occupancy", "trace"):
        assert np.array_equal(with_sweep[layer][0], as_senses[layer][0]), layer
        assert with_sweep[layer][1] == as_senses[layer][1], layer
    # and a tick that steers first maps them in settle(), to the same map
    assert (_brain_map([first, second], steer_first=True).map.digest()
            == _brain_map([first, second], steer_first=False).map.digest())
    # without its sweep the map holds less: the trace misses the poses in between
    without = _brain_map([first, Sense(t=1, robot=0, pose=second.pose, ranges=second.ranges,
                                       neighbours=(), collided=False, final=False)],
                         steer_first=False).map.snapshot()
    assert int(with_sweep["trace"][0].sum()) > int(without["trace"][0].sum())
