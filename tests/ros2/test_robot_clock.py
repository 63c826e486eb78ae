"""A ROS 2 robot whose /clock first appears after the agent has run ticks on this
machine's clock: the agent's ticks go on without going backwards, it says by how much it
shifted them, steers on the robot's clock from then on, and ends at tick `iterations - 1`
of that clock. The robot is tests/ros2/test_robot_agent.py's scripted one, which switches
its stamps to a simulated time and publishes it on /clock."""

from __future__ import annotations

import re
import threading
import time

import pytest

from swarm.core.keys import Keys
from swarm.core.messages import Sense
from swarm.ros2 import msgs, rmw
from tests.ros2 import test_bridge, test_robot_agent
from tests.ros2.test_bridge import wait_for
from tests.ros2.test_robot_agent import GID, Agent, Robot, moving

pytestmark = pytest.mark.net
router = test_bridge.router
session = test_robot_agent.session
ITERATIONS = 60
SIM_START_NS = 4_000_000_000  # the /clock's first time: its tick 40 at dt 0.1 s


class LateClock(Robot):
    """Scans on this machine's clock until `clocked` is set, then on a /clock of its own
    that starts at SIM_START_NS and runs at the scan rate."""

    def __init__(self, z, ns: str):
        self.clocked = threading.Event()
        self.sim_ns = SIM_START_NS
        super().__init__(z, ns, stamped=False)

    def _loop(self) -> None:
        while not self.stop.wait(0.05):
            if not self.clocked.is_set():
                stamp = time.time_ns()
            else:
                stamp, self.sim_ns = self.sim_ns, self.sim_ns + 50_000_000
                self.z.put(rmw.topic_key(0, "/clock", msgs.CLOCK), msgs.clock(stamp),
                           attachment=rmw.attachment(self.seq, time.time_ns(), GID))
            with self.lock:
                odom = msgs.odometry(0, self.pose, (0.0, 0.0), stamp)
                scan = self.scan(stamp)
            self._put("odom", msgs.ODOMETRY, odom)
            self._put("scan", msgs.LASER_SCAN, scan)


def test_ticks_never_go_backwards_when_a_clock_appears(router, session, tmp_path) -> None:
    robot = LateClock(session, "/robot_0")
    agent = Agent(router, session, tmp_path, False, "--set", f"iterations={ITERATIONS}")
    ticks: list[Sense] = []
    lock = threading.Lock()

    def on_sense(sample) -> None:
        with lock:
            ticks.append(Sense.decode(sample.payload.to_bytes()))

    sub = session.declare_subscriber(Keys(agent.run_id).sense(0), on_sense)
    try:
        wait_for(lambda: len(ticks) >= 10, 60, "no 10 ticks on this machine's clock: "
                 + agent.text())
        with lock:
            wall = [s.t for s in ticks]
        robot.clocked.set()
        wait_for(lambda: agent.saw("ros2-clock"), 20, "no ros2-clock event: " + agent.text())
        t0 = time.monotonic()
        wait_for(lambda: moving(robot, t0), 20, "it does not steer on the /clock's stamps")
        assert agent.proc.wait(60) == 0, agent.text()  # it ends on its own, at the clock's end
    finally:
        sub.undeclare()
        code = agent.close()
        robot.close()
    assert code == 0
    with agent.lock:
        (ev,) = [e for e in agent.events if e.kind == "ros2-clock"]
    m = re.search(r"shifted by (\d+), they go on from tick (\d+)", ev.text)
    assert m is not None, ev.text
    shift, resume = int(m.group(1)), int(m.group(2))
    assert resume == ev.t + 1 and ev.t >= max(wall)
    got = [s.t for s in ticks]
    assert got == sorted(set(got)), "a tick ran twice or went backwards"
    # from the switch on, tick minus shift is the /clock's own tick
    first = min(t for t in got if t >= resume)
    assert first - shift >= SIM_START_NS // 100_000_000
    # on the clock: the last tick is the clock's tick iterations - 1, and only it is final
    assert ticks[-1].final and ticks[-1].t - shift == ITERATIONS - 1
    assert not any(s.final for s in ticks[:-1])
    assert len(got) < ITERATIONS  # the clock's end came before the count's
