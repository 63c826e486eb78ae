"""The summary's figures of killed robots (retention, recovered, dropped_at), on hand-built logs."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.messages import Event, RobotTruth, Truth
from swarm.core.settings import Settings
from swarm.core.world import load_world
from swarm.runlog.summary import RunData, _truth, fault_figures, table

pytestmark = pytest.mark.unit


def run_data(paths: dict[int, list[int]], death: dict[int, int], *, senses: bool = True,
             back: dict[int, int] | None = None) -> RunData:
    """Robot k is in sector paths[k][t] at tick t; robot k dies at death[k] (a planned kill:
    `fault` and `death` events) and comes back at back[k]."""
    ticks = len(next(iter(paths.values())))
    s = Settings().replace(world="rooms1", robots=len(paths), iterations=ticks)
    data = RunData(s, load_world(s.world), "hand")
    back = back or {}

    def alive(k: int, t: int) -> bool:
        return not (k in death and death[k] <= t < back.get(k, ticks))

    for t in range(ticks):
        rows = tuple(RobotTruth(k, 1.0, 1.0, 0.0, alive(k, t), path[t], False)
                     for k, path in sorted(paths.items()))
        _truth(data, Truth(t=t, robots=rows, starts=(), links=()))
        if senses:
            data.listed[t] = {k for k in paths if alive(k, t)}
    for k, t in death.items():
        data.events += [Event(t=t, kind="fault", robot=k, source="world", reason="kill", text=""),
                        Event(t=t, kind="death", robot=k, source="world", reason="planned", text="")]
    for k, t in back.items():
        data.events.append(Event(t=t, kind="rejoin", robot=k, source="world", reason="planned", text=""))
    return data


def sectors(n: int, *ids: int) -> np.ndarray:
    out = np.zeros(n, dtype=bool)
    out[list(ids)] = True
    return out


def test_a_robot_that_merged_everything_before_dying_keeps_all_of_it():
    # robot 1 walks sectors 0, 1, 2 and dies at tick 3, after robot 0 merged its map:
    # robot 0's final trace has those sectors beside its own (5)
    data = run_data({0: [5, 5, 5, 5, 5], 1: [0, 1, 2, 3, 3], 2: [9, 9, 9, 9, 9]}, {1: 3})
    n = data.world.n_sectors
    final = {0: sectors(n, 0, 1, 2, 5), 1: sectors(n, 0, 1, 2), 2: sectors(n, 9)}
    figs, survivors = fault_figures(data, final)
    f = figs["1"]
    assert (f["fault_tick"], f["death_tick"], f["dropped_at"]) == (3, 3, 3)
    assert f["visited_before"] == 3  # sector 3 only after its death: not counted
    assert f["retention"] == 1.0 and f["lost_sectors"] == []
    assert f["retention_merged"] == 1.0  # no survivor walked 0, 1 or 2: merging kept them
    assert not f["restarted"] and f["recovered"] is None
    assert survivors == pytest.approx(5 / n)  # sectors 0, 1, 2, 5 and 9 over rooms1's


def test_a_robot_that_met_nobody_keeps_what_the_others_visited_themselves():
    # robot 1 walked 0, 1, 2, 3; the survivors never merged its map but walked 1 and 3
    data = run_data({0: [1, 1, 1, 1, 1], 1: [0, 1, 2, 3, 3], 2: [3, 3, 3, 3, 3]}, {1: 4})
    n = data.world.n_sectors
    final = {0: sectors(n, 1), 1: sectors(n, 0, 1, 2, 3), 2: sectors(n, 3)}
    f = fault_figures(data, final)[0]["1"]
    assert f["visited_before"] == 4
    assert f["retention"] == pytest.approx(2 / 4)
    assert f["retention_merged"] == 0.0
    assert f["lost_sectors"] == [0, 2]


def test_a_restarted_robot_recovers_what_its_own_map_holds_again():
    data = run_data({0: [5] * 6, 1: [0, 1, 2, 3, 3, 4]}, {1: 2}, back={1: 4})
    n = data.world.n_sectors
    # its checkpoint had sector 0 only; after the restart it walks 3 and 4
    final = {0: sectors(n, 5), 1: sectors(n, 0, 3, 4)}
    f = fault_figures(data, final)[0]["1"]
    assert f["restarted"] and f["visited_before"] == 2  # sectors 0 and 1, before tick 2
    assert f["recovered"] == pytest.approx(1 / 2)
    assert f["retention"] == 0.0  # the survivor (robot 0) has neither


def test_without_logged_senses_the_truth_says_when_a_robot_was_dropped():
    data = run_data({0: [5] * 5, 1: [0, 1, 2, 3, 3]}, {1: 3}, senses=False)
    n = data.world.n_sectors
    f = fault_figures(data, {0: sectors(n, 0), 1: sectors(n, 0, 1, 2)})[0]["1"]
    assert f["dropped_at"] == 3 and f["visited_before"] == 3


def test_a_run_without_deaths_has_no_fault_figures():
    data = run_data({0: [5] * 3, 1: [0, 1, 2]}, {})
    n = data.world.n_sectors
    assert fault_figures(data, {0: sectors(n, 5), 1: sectors(n, 0)}) == ({}, None)


def test_the_table_says_what_a_killed_robot_left_behind():
    summary = {
        "robots": {}, "config": {"world": "rooms1"}, "iterations": 5,
        "rejected_messages": {"total": 0},
        "team": {"explored_fraction": 0.5, "explored_fraction_survivors": 0.25,
                 "exploration_time": None, "surveillance_interval": None},
        "faults": {"robots": {"1": {"fault_tick": 3, "death_tick": 3, "dropped_at": 3,
                                    "visited_before": 4, "retention": 0.5,
                                    "retention_merged": 0.25,
                                    "lost_sectors": [0, 2], "restarted": False,
                                    "recovered": None}}},
    }
    text = table(summary)
    assert "robot 1: killed at 3, dropped by the world at 3" in text
    assert "retention 50% of the 4 sectors it visited (25% only by merging)" in text
    assert "no survivor has sectors [0, 2]" in text
    assert "survivors explored 25.0%" in text
