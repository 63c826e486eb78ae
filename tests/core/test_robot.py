"""RobotBrain's two-phase tick, checkpoints, Algorithm 1 in the brain, and run determinism
(swarm/core/robot.py; the in-process harness world_server/inprocess.py).

The `sim` tests run the harness (pymunk); the `unit` tests drive one brain with made-up
senses. The harness is imported where it runs, so that `-m unit` never loads pymunk."""

from __future__ import annotations

import hashlib
import math
from typing import TYPE_CHECKING

import numpy as np
import pytest

from swarm.core import metrics
from swarm.core.geometry import Pose2D
from swarm.core.integration import IntegrationSchedule, plan_shares
from swarm.core.messages import Neighbour, Sense, Share
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.core.snapshot import map_tiles
from swarm.core.world import rasterise

if TYPE_CHECKING:
    from world_server.inprocess import InProcessRun

TICKS = 160  # past itbegin_threshold (100) and one it_interval (50) more
SETTINGS = Settings(robots=2, iterations=TICKS, seed=1)


def state_digest(brain: RobotBrain) -> str:
    """sha256 of every stored array of a brain's map (values, stamps, tiles, versions)."""
    m = brain.map
    h = hashlib.sha256(str(m.time).encode())
    for g in (m.occupancy.grid, m.pheromone.grid, m.pheromone.stamp, m.trace.grid):
        h.update(np.asarray([g.tx0, g.ty0, *g.data.shape], dtype=np.int64).tobytes())
        for name in ("data", "allocated", "version", "pending"):
            a = getattr(g, name, None)  # `pending`: the versions' dead band, where kept
            if a is not None:
                h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def trajectory(run: InProcessRun) -> list[tuple]:
    return [tuple((r.robot, r.x, r.y, r.theta) for r in t.robots) for t in run.truths]


class Recording:
    """What each brain of a run received and produced, tick by tick."""

    def __init__(self, run: InProcessRun):
        self.senses: dict[int, list[Sense]] = {k: [] for k in run.brains}
        self.inbox: dict[int, list[list[Share]]] = {k: [] for k in run.brains}
        self.outbox: dict[int, list[list[Share]]] = {k: [] for k in run.brains}
        self.cmds: dict[int, list] = {k: [] for k in run.brains}
        for k, brain in run.brains.items():
            self._wrap(k, brain)

    def _wrap(self, k: int, brain: RobotBrain) -> None:
        on_sense, on_shares = brain.on_sense, brain.on_shares

        def sense(s):
            self.senses[k].append(s)
            out = on_sense(s)
            self.outbox[k].append(list(out))
            return out

        def shares(sh):
            self.inbox[k].append(list(sh))
            cmd = on_shares(sh)
            self.cmds[k].append(cmd)
            return cmd

        brain.on_sense, brain.on_shares = sense, shares  # type: ignore[method-assign]


@pytest.fixture(scope="module")
def recorded():
    from world_server.inprocess import InProcessRun

    run = InProcessRun.create(SETTINGS)
    rec = Recording(run)
    run.run(TICKS)
    return run, rec


def replay(brain: RobotBrain, rec: Recording, k: int, ticks: range):
    cmds, outs = [], []
    for t in ticks:
        outs.append([s.encode() for s in brain.on_sense(rec.senses[k][t])])
        cmds.append(brain.on_shares(rec.inbox[k][t]))
    return cmds, outs


@pytest.mark.sim
def test_steer_first_ends_each_plan_free_tick_as_the_two_phases_do(recorded):
    """The agent's fast path (cmd first, then map the scan and deposit) gives the same
    cmds and the same map, bit for bit, as on_sense + on_shares; ticks with shares in
    their plan still take the two phases."""
    run, rec = recorded
    for k in run.brains:
        two, fast = RobotBrain(k, SETTINGS), RobotBrain(k, SETTINGS)
        cmds_two, _ = replay(two, rec, k, range(TICKS))
        cmds_fast, quick = [], 0
        for t in range(TICKS):
            sense = rec.senses[k][t]
            if sense.share_to or sense.await_from:
                fast.on_sense(sense)
                cmd = fast.decide(rec.inbox[k][t])
            else:
                cmd = fast.steer_first(sense)
                quick += 1
            fast.settle()
            cmds_fast.append(cmd)
        assert quick > TICKS * 0.9 and cmds_fast == cmds_two
        assert state_digest(fast) == state_digest(two)
        assert fast.rng.bit_generator.state == two.rng.bit_generator.state
        assert fast.counters == two.counters
    planned = next(s for s in rec.senses[0] if s.share_to)
    with pytest.raises(ValueError, match="use on_sense"):
        RobotBrain(0, SETTINGS).steer_first(planned)


# -- the recorded run itself ------------------------------------------------------------------

@pytest.mark.sim
def test_the_run_integrates_and_its_merged_map_matches_the_world(recorded):
    run, rec = recorded
    assert all(b.counters.integrations >= 1 for b in run.brains.values())
    truth = rasterise(run.world, SETTINGS.cell_size)
    for k, brain in run.brains.items():
        arr, corner = brain.map.occupancy.grid.dense()
        start = run.sim.robots[k].start
        assert metrics.map_accuracy(arr, corner, SETTINGS.cell_size, start, truth) >= 0.98


@pytest.mark.sim
def test_odometry_is_the_pose_in_the_own_frame(recorded):
    run, rec = recorded
    for k in run.brains:
        start = run.sim.robots[k].start
        for t in (0, 50, TICKS - 1):
            true = run.truths[t].robots[k]
            own = start.inverse() * Pose2D(true.x, true.y, true.theta)
            np.testing.assert_allclose(rec.senses[k][t].pose, own, atol=1e-9)


@pytest.mark.sim
def test_shares_follow_algorithm_1(recorded):
    """No share before itbegin_threshold; per pair, more than it_interval ticks apart;
    the first share carries every tile, later ones fewer."""
    run, rec = recorded
    sent = 0
    for k in run.brains:
        by_peer: dict[int, list[Share]] = {}
        for out in rec.outbox[k]:
            for share in out:
                by_peer.setdefault(share.to, []).append(share)
        for shares in by_peer.values():
            ticks = [s.t for s in shares]
            sent += len(ticks)
            assert ticks[0] >= SETTINGS.itbegin_threshold
            assert all(b - a > SETTINGS.it_interval for a, b in zip(ticks, ticks[1:],
                                                                    strict=False))
    assert sent >= 2


@pytest.mark.sim
def test_the_radio_exchange_gives_the_paper_exchange_run_for_fewer_bytes():
    """One broadcast per tick instead of one share per peer: every robot decodes the same
    tiles, so the run is the same bit for bit; only the bytes sent shrink."""
    from world_server.inprocess import InProcessRun

    s = SETTINGS.replace(robots=4, iterations=36, itbegin_threshold=5, it_interval=12)
    runs = {ex: InProcessRun.create(s.replace(exchange=ex)).run() for ex in ("paper", "radio")}
    paper, radio = runs["paper"], runs["radio"]
    assert trajectory(paper) == trajectory(radio)
    for k in paper.brains:
        assert state_digest(paper.brains[k]) == state_digest(radio.brains[k])
        a, b = paper.brains[k].counters, radio.brains[k].counters
        assert (a.integrations, a.shares_sent) == (b.integrations, b.shares_sent) != (0, 0)
    sent = {ex: sum(b.counters.bytes_sent for b in r.brains.values()) for ex, r in runs.items()}
    assert sent["radio"] < 0.6 * sent["paper"]


# -- checkpoints -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def uninterrupted(recorded):
    """Robot 0 replayed from its recorded inputs, start to end."""
    run, rec = recorded
    whole = RobotBrain(0, SETTINGS)
    cmds, outs = replay(whole, rec, 0, range(TICKS))
    return whole, cmds, outs


@pytest.mark.sim
def test_a_replay_is_the_run(recorded, uninterrupted):
    run, rec = recorded
    whole, cmds, outs = uninterrupted
    assert cmds == rec.cmds[0]
    assert outs == [[s.encode() for s in out] for out in rec.outbox[0]]
    assert state_digest(whole) == state_digest(run.brains[0])


@pytest.mark.sim
@pytest.mark.parametrize("cut,streamed", [(37, False), (120, False), (120, True)])
def test_checkpoint_restore_continues_bit_for_bit(recorded, uninterrupted, cut, streamed,
                                                 tmp_path):
    run, rec = recorded
    k = 0
    whole, cmds_a, outs_a = uninterrupted
    first = RobotBrain(k, SETTINGS)
    cmds_b, outs_b = replay(first, rec, k, range(cut))
    if streamed:  # what the agent process does: stream into a file, atomically
        from swarm.runtime.atomic import open_atomic
        with open_atomic(tmp_path / "r.ckpt") as f:
            first.checkpoint_into(f)
        blob = (tmp_path / "r.ckpt").read_bytes()
        assert not list(tmp_path.glob("*.tmp"))
    else:
        blob = first.checkpoint()
    del first
    resumed = RobotBrain.restore(blob)
    more_cmds, more_outs = replay(resumed, rec, k, range(cut, TICKS))
    assert cmds_b + more_cmds == cmds_a
    assert outs_b + more_outs == outs_a
    assert state_digest(resumed) == state_digest(whole)
    assert resumed.counters == whole.counters
    assert resumed.rng.bit_generator.state == whole.rng.bit_generator.state


@pytest.mark.unit
def test_restore_refuses_other_blobs():
    import pickle
    with pytest.raises(ValueError):
        RobotBrain.restore(pickle.dumps({"version": 99}))


# -- Algorithm 1 in the brain ------------------------------------------------------------------

def fake_sense(t: int, robot: int = 0, peer: int = 1, rng: float = 2.0,
               share_to: tuple[int, ...] = ()) -> Sense:
    s = SETTINGS
    return Sense(t=t, robot=robot, pose=(0.05 * t, 0.0, 0.0),
                 ranges=np.full(s.laser_beams, s.laser_range, np.float32),
                 neighbours=(Neighbour(peer, rng, 0.5),), collided=False, final=False,
                 share_to=share_to)


def plan_pair(t: int, schedules: dict, rng: float = 2.0, radius: float = SETTINGS.radius):
    nbs = {0: (Neighbour(1, rng, 0.5),), 1: (Neighbour(0, rng, -0.5),)}
    return plan_shares(t, nbs, schedules, radius)


@pytest.mark.unit
def test_plan_follows_algorithm_1_and_the_brain_shares_what_it_says():
    schedules = {k: IntegrationSchedule.from_settings(SETTINGS) for k in (0, 1)}
    brain = RobotBrain(0, SETTINGS)
    when, tiles_then = {}, {}
    for t in range(260):
        plan = plan_pair(t, schedules)
        # both directions on the same ticks, and each side waits for exactly the other
        assert (plan.share_to[0] == (1,)) == (plan.share_to[1] == (0,))
        assert plan.await_from[0] == ((1,) if plan.share_to[1] else ())
        assert plan.await_from[1] == ((0,) if plan.share_to[0] else ())
        for share in brain.on_sense(fake_sense(t, share_to=plan.share_to[0])):
            when[t] = share
            tiles_then[t] = len(map_tiles(brain.map)[0])
    assert sorted(when) == [100, 151, 202, 253]
    assert all(s.to == 1 and s.sender == 0 for s in when.values())
    assert when[100].tile_count == tiles_then[100] > 0  # the first share: every tile
    assert when[151].tile_count < tiles_then[151]  # later shares carry only changes


@pytest.mark.unit
def test_plan_pairs_only_robots_in_range_and_alive():
    schedules = {k: IntegrationSchedule.from_settings(SETTINGS) for k in (0, 1, 2)}
    for t in range(120):
        plan = plan_pair(t, schedules, rng=SETTINGS.radius + 0.5)
        assert plan.share_to == {0: (), 1: ()} and plan.await_from == {0: (), 1: ()}
    # robot 2 is measured but not sensed this tick (dead): nobody shares with it
    nbs = {0: (Neighbour(1, 1.0, 0.0), Neighbour(2, 1.0, 0.0)), 1: (Neighbour(0, 1.0, 0.0),)}
    plan = plan_shares(150, nbs, schedules, SETTINGS.radius)
    assert plan.share_to == {0: (1,), 1: (0,)} and 2 not in plan.await_from


@pytest.mark.unit
def test_brain_refuses_a_plan_naming_a_peer_out_of_range():
    brain = RobotBrain(0, SETTINGS)
    far = fake_sense(150, rng=SETTINGS.radius + 0.5, share_to=(1,))
    assert brain.on_sense(far) == []
    stranger = fake_sense(150, share_to=(5,))
    assert brain.on_sense(stranger) == []
    assert brain.counters.rejected == {"plan": 2}


@pytest.mark.unit
def test_receiver_integrates_a_peer_only_on_the_algorithm_1_schedule():
    """A peer that shares every tick (a restarted or misbehaving robot) is still integrated
    only from itbegin_threshold on and more than it_interval ticks apart."""
    s = SETTINGS.replace(itbegin_threshold=10, it_interval=5)
    brain = RobotBrain(0, s)
    peer = RobotBrain(1, SETTINGS.replace(itbegin_threshold=0, it_interval=0))
    integrated = []
    for t in range(30):
        brain.on_sense(fake_sense(t))
        shares = peer.on_sense(fake_sense(t, robot=1, peer=0, share_to=(0,)))
        assert len(shares) == 1  # the peer shares every tick
        before = brain.counters.integrations
        brain.on_shares(shares)
        peer.on_shares([])
        if brain.counters.integrations > before:
            integrated.append(t)
    assert integrated == [10, 16, 22, 28]


@pytest.mark.unit
def test_a_tick_of_several_merges_reports_its_progress_and_ends_the_same():
    """`decide(progress=...)` is told after each sender but the first (the process layer
    tells the world the tick is under way); the tick ends in the same state without it."""
    s = SETTINGS.replace(itbegin_threshold=0, it_interval=0)
    peers = (1, 2, 3)

    def sense(t: int, robot: int, others: tuple[int, ...], share_to=()) -> Sense:
        return Sense(t=t, robot=robot, pose=(0.3 * robot + 0.05 * t, 0.2 * t, 0.0),
                     ranges=np.full(s.laser_beams, s.laser_range, np.float32),
                     neighbours=tuple(Neighbour(j, 2.0, 0.5 * j) for j in others),
                     collided=False, final=False, share_to=share_to)

    shares = []
    for j in peers:
        peer = RobotBrain(j, s)
        shares += peer.on_sense(sense(0, j, (0,), share_to=(0,)))
    calls: list[tuple[int, int]] = []
    digests = []
    for progress in (None, lambda done, of: calls.append((done, of))):
        brain = RobotBrain(0, s)
        brain.on_sense(sense(0, 0, peers))
        brain.decide(shares, progress=progress)
        brain.settle()
        assert brain.counters.integrations == 3
        digests.append(state_digest(brain))
    assert calls == [(1, 3), (2, 3)]
    assert digests[0] == digests[1]


# -- the time a merge costs (merge_cost_ticks, merge_cost_kbit_s) ------------------------------

COST = SETTINGS.replace(itbegin_threshold=10, it_interval=5)


def peer_shares(ticks: int, every: bool = True) -> list[list[Share]]:
    """Robot 1's shares to robot 0 at each tick: every tick, or on Algorithm 1's."""
    peer = RobotBrain(1, COST.replace(itbegin_threshold=0, it_interval=0) if every else COST)
    out = []
    for t in range(ticks):
        when = every or t in (10, 16, 22, 28)
        out.append(peer.on_sense(fake_sense(t, robot=1, peer=0, share_to=(0,) if when else ())))
        peer.on_shares([])
    return out


def drive(brain: RobotBrain, shares: list[list[Share]], ticks: range) -> list:
    cmds = []
    for t in ticks:
        brain.on_sense(fake_sense(t))
        cmds.append(brain.on_shares(shares[t]))
    return cmds


@pytest.mark.unit
def test_a_merge_stands_the_robot_still_for_merge_cost_ticks():
    """Each merge (ticks 10, 16, 22, 28 on the schedule) holds the robot for 3 ticks from
    its own on: those cmds say `still` at the robot's heading, the others drive; no cost,
    no still tick."""
    shares = peer_shares(30)
    brain = RobotBrain(0, COST.replace(merge_cost_ticks=3))
    cmds = drive(brain, shares, range(30))
    still = [c.t for c in cmds if c.still]
    assert still == [10, 11, 12, 16, 17, 18, 22, 23, 24, 28, 29]
    assert brain.counters.stood_still == 11 and brain.still_ticks == 1
    assert all(c.heading == 0.0 for c in cmds if c.still)  # fake_sense's heading
    assert brain.counters.as_dict()["stood_still"] == 11
    free = RobotBrain(0, COST)
    assert not any(c.still for c in drive(free, shares, range(30)))
    assert free.counters.integrations == brain.counters.integrations == 4


@pytest.mark.unit
def test_received_bytes_stand_the_robot_still_at_the_radio_bit_rate():
    """At merge_cost_kbit_s a share of B bytes holds the robot ceil(8 B / (rate dt)) more
    ticks, from the tick it arrives."""
    shares = peer_shares(30, every=False)
    rate = 40.0  # [kbit/s]: 500 bytes per 0.1 s tick
    brain = RobotBrain(0, COST.replace(merge_cost_kbit_s=rate))
    cmds = drive(brain, shares, range(30))
    want, left = [], 0
    for t in range(30):
        left += sum(math.ceil(len(sh.tiles) * 8 / (rate * 1000 * COST.dt)) for sh in shares[t])
        if left:
            want.append(t)
            left -= 1
    assert len(shares[10][0].tiles) > 1000  # the first share holds the robot several ticks
    assert [c.t for c in cmds if c.still] == want and want[0] == 10
    assert brain.counters.stood_still == len(want) < 30


@pytest.mark.unit
def test_checkpoint_restore_mid_stand_still_continues_bit_for_bit():
    shares = peer_shares(24)
    s = COST.replace(merge_cost_ticks=4)
    whole = RobotBrain(0, s)
    first = drive(whole, shares, range(24))
    cut = RobotBrain(0, s)
    head = drive(cut, shares, range(12))  # merged at 10: standing still until 13
    assert head[-1].still and cut.still_ticks == 2
    resumed = RobotBrain.restore(cut.checkpoint())
    assert resumed.still_ticks == 2
    assert head + drive(resumed, shares, range(12, 24)) == first
    assert state_digest(resumed) == state_digest(whole)
    assert resumed.counters.stood_still == whole.counters.stood_still > 0


# -- determinism -------------------------------------------------------------------------------

@pytest.mark.sim
def test_same_seed_same_run_bit_for_bit(recorded):
    from world_server.inprocess import InProcessRun

    run_a, rec = recorded
    run_b = InProcessRun.create(SETTINGS).run(TICKS)
    assert trajectory(run_a) == trajectory(run_b)
    for k in run_a.brains:
        assert state_digest(run_a.brains[k]) == state_digest(run_b.brains[k])
        assert run_a.brains[k].counters == run_b.brains[k].counters


@pytest.mark.sim
def test_frontier_same_seed_same_run_bit_for_bit():
    from world_server.inprocess import InProcessRun

    s = SETTINGS.replace(strategy="frontier", iterations=60)
    run_a, run_b = (InProcessRun.create(s).run(60) for _ in range(2))
    assert trajectory(run_a) == trajectory(run_b)
    for k, brain in run_a.brains.items():
        other = run_b.brains[k]
        assert state_digest(brain) == state_digest(other) and brain.counters == other.counters
        assert brain.counters.strategy["plans"] >= 2
        np.testing.assert_array_equal(brain.strategy.path, other.strategy.path)


@pytest.mark.sim
def test_another_seed_gives_another_run(recorded):
    from world_server.inprocess import InProcessRun

    run_a, _ = recorded
    n = 20
    run_c = InProcessRun.create(SETTINGS.replace(seed=2)).run(n)
    assert trajectory(run_c) != trajectory(run_a)[:n]
    assert run_c.sim.robots[0].start != run_a.sim.robots[0].start
    # the robots' own streams differ too: same start poses, different seeds, different turns
    a, b = RobotBrain(0, SETTINGS), RobotBrain(0, SETTINGS.replace(seed=2))
    assert a.rng.random() != b.rng.random()
