"""`comparable`: what two same-seed runs must agree on."""

from __future__ import annotations

import pytest

from swarm.core.keys import Topics
from swarm.runlog.summary import comparable, share_kbit_s, table

pytestmark = pytest.mark.unit


def test_comparable_ignores_where_and_when_but_not_what():
    a = {"run_id": "a", "wall_time_s": 3.0, "config": {"realtime": 0.0, "seed": 1},
         "faults": {"injected": [1], "clock_stalls": [2], "events": []}, "team": {"x": 1}}
    b = {"run_id": "b", "wall_time_s": 9.0, "config": {"realtime": 2.0, "seed": 1},
         "faults": {"injected": [], "clock_stalls": [], "events": []}, "team": {"x": 1}}
    assert comparable(a) == comparable(b)
    c = {**b, "config": {"realtime": 2.0, "seed": 2}}
    assert comparable(a) != comparable(c)
    d = {**b, "team": {"x": 2}}
    assert comparable(a) != comparable(d)


def test_share_bit_rate_is_per_simulated_second():
    # 125 kB in 1000 ticks of 0.1 s: 1 Mbit over 100 simulated seconds
    assert share_kbit_s(125_000, 1000, 0.1) == pytest.approx(10.0)
    assert share_kbit_s(125_000, 1000, 0.5) == pytest.approx(2.0)
    assert share_kbit_s(125_000, 0, 0.1) is None
    robot = {"explored_fraction": 0.5, "mapped_area_fraction": 0.4, "map_accuracy": 0.9,
             "integrations": 3, "shares_sent": 4, "bytes_sent": 125_000,
             "full_map_bytes": 200_000, "share_kbit_s": 10.0, "collisions": 0, "alive": True}
    summary = {"robots": {"0": robot}, "config": {"world": "rooms1", "dt": 0.1},
               "iterations": 1000, "rejected_messages": {"total": 0},
               "team": {"explored_fraction": 0.5, "exploration_time": None,
                        "surveillance_interval": None, "share_kbit_s_per_robot": 10.0}}
    text = table(summary)
    assert "kbit/s" in text.splitlines()[0]
    assert "shares: 10.0 kbit/s per robot in simulated time (dt = 0.1 s)" in text


def test_the_robot_of_a_wire_channel():
    assert Topics.sender_of("/zenoh/robot/12/map") == 12 == Topics.robot_of("/zenoh/robot/12/s")
    for other in ("/zenoh/world/truth", "/robot_1/occupancy", "/zenoh/robot/x/map", "/zenoh/r"):
        assert Topics.sender_of(other) == -1 and Topics.robot_of(other) is None


def test_the_shares_to_a_robot():
    to_2 = Topics.shares_to(2)
    assert [m.group(1) for t in ("/zenoh/robot/0/share/2", "/zenoh/robot/13/share/2")
            if (m := to_2.match(t))] == ["0", "13"]
    for other in ("/zenoh/robot/0/share/12", "/zenoh/robot/x/share/2", "/zenoh/robot/0/share/2/x",
                  "/robot/0/share/2"):
        assert to_2.match(other) is None
