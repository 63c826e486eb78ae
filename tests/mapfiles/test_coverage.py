"""The field's exploration metrics on small synthetic inputs with known answers
(swarm/core/coverage.py, swarm/runlog/field_metrics.figures)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.core.coverage import Coverage, explorable, first_reached
from swarm.core.world import World, rasterise
from swarm.runlog.field_metrics import figures

pytestmark = pytest.mark.unit


def corridor() -> tuple[World, Coverage]:
    """A 7 x 3 m world on 1 m cells: the boundary fills the outer ring, leaving the five
    free cells x = 1..5 of row 1; one beam straight ahead, 4 m range."""
    world = World("corridor", 7.0, 3.0, (1, 1), (1.0, 1.0, 6.0, 2.0), np.zeros((0, 4)))
    truth = rasterise(world, 1.0)
    cov = Coverage(truth, explorable(world, truth), np.array([0.0]), 4.0, robots=2)
    return world, cov


def test_explorable_is_the_free_cells_joined_to_the_start():
    world = World("two", 7.0, 3.0, (1, 1), (1.0, 1.0, 3.0, 2.0),
                  np.array([[3.5, 0.0, 3.5, 3.0]]))  # a wall across cell x = 3
    truth = rasterise(world, 1.0)
    area = explorable(world, truth)
    assert np.flatnonzero(area[1]).tolist() == [1, 2]  # x = 4, 5 are free but cut off
    assert area.sum() == 2


def test_known_coverage_times_spread_and_overlap():
    _w, cov = corridor()
    assert cov.free_cells == 5
    cov.add(0, 0, (1.5, 1.5, 0.0), np.array([3.2]))  # steps 0.5, 1.5, 2.5: x = 2, 3, 4
    cov.add(1, 2, (5.5, 1.5, math.pi), np.array([2.2]))  # steps 0.5, 1.5: x = 5, 4
    cov.add(0, 3, (3.5, 1.5, math.pi), np.array([9.0]))  # clipped to 4 m: x = 3, 2, 1, 0
    tracks = {0: [(1.5, 1.5), (2.5, 1.5), (3.5, 1.5)], 1: [(5.5, 1.5), (5.5, 4.5)]}
    fig = figures(cov, ticks=6, tracks=tracks, bytes_sent={0: 100, 1: 300}, dt=0.5)
    # the team: 3 cells at tick 0, 4 at tick 2, all 5 at tick 3
    assert cov.team_counts(6).tolist() == [3, 0, 1, 1, 0, 0]
    assert (fig["time_to_90"], fig["time_to_99"], fig["reached_99"]) == (3, 3, True)
    assert fig["time_to_99_s"] == 1.5 and fig["coverage_at"] == 3
    assert fig["coverage"] == {"0": 0.8, "1": 0.4}
    assert fig["coverage_spread"] == pytest.approx(0.2)
    assert fig["overlap_rate"] == pytest.approx(0.2)
    assert fig["path_length"] == {"0": 2.0, "1": 3.0}
    assert fig["bytes_sent"] == {"0": 100, "1": 300} and fig["bytes_sent_per_robot"] == 200
    assert fig["explorable_area_m2"] == 5.0 and fig["team_coverage"] == 1.0


def test_a_time_never_reached_is_the_runs_length():
    _w, cov = corridor()
    cov.add(0, 1, (1.5, 1.5, 0.0), np.array([3.2]))
    fig = figures(cov, ticks=10, tracks={}, bytes_sent={}, dt=0.1)
    assert (fig["time_to_90"], fig["time_to_99"]) == (10, 10)
    assert not fig["reached_90"] and fig["coverage_at"] == 9
    assert fig["coverage"] == {"0": 0.6, "1": 0.0}
    assert fig["overlap_rate"] == pytest.approx(-0.4)  # Explore-Bench's: sum - 1
    assert fig["path_length"] == {"0": 0.0, "1": 0.0}


def test_the_first_tick_counts_whatever_the_order_scans_come_in():
    _w, a = corridor()
    _w, b = corridor()
    scans = [(0, 5, (1.5, 1.5, 0.0), [3.2]), (0, 2, (1.5, 1.5, 0.0), [1.2]),
             (1, 4, (5.5, 1.5, math.pi), [4.0])]
    for k, t, pose, r in scans:
        a.add(k, t, pose, np.array(r))
    for k, t, pose, r in reversed(scans):
        b.add(k, t, pose, np.array(r))
    assert np.array_equal(a.first, b.first)
    assert a.seen_by(2).tolist() == [0.2, 0.0] and a.seen_by(5).tolist() == [0.6, 0.8]


def test_bad_scans_are_refused():
    _w, cov = corridor()
    with pytest.raises(ValueError, match="robot 2"):
        cov.add(2, 0, (1.5, 1.5, 0.0), np.array([1.0]))
    with pytest.raises(ValueError, match="2 ranges"):
        cov.add(0, 0, (1.5, 1.5, 0.0), np.array([1.0, 1.0]))


def test_first_reached():
    assert first_reached(np.array([1, 0, 3, 5]), 10, 0.9) == 3
    assert first_reached(np.array([1, 0, 3, 5]), 10, 0.4) == 2
    assert first_reached(np.array([1, 0]), 10, 0.9) is None
    assert first_reached(np.array([]), 0, 0.9) is None


def test_coverage_keeps_each_cells_first_tick_whatever_the_order_of_its_scans():
    world = World("box", 10.0, 6.0, (1, 1), (0.5, 0.5, 9.5, 5.5), np.zeros((0, 4)))
    truth = rasterise(world, 0.1)
    angles = np.linspace(-np.pi / 2, np.pi / 2, 31)
    cov = Coverage(truth, explorable(world, truth), angles, 4.0, robots=1)
    rng = np.random.default_rng(0)
    marks = {}
    for t in rng.permutation(40):  # ticks out of order, as a sense before its truth gives
        pose = (float(rng.uniform(1, 9)), float(rng.uniform(1, 5)), float(rng.uniform(-3, 3)))
        ranges = rng.uniform(0.3, 4.0, angles.size).astype(np.float32)
        alone = Coverage(truth, explorable(world, truth), angles, 4.0, robots=1)
        alone.add(0, 0, pose, ranges)
        marks[int(t)] = alone.first[0] == 0
        cov.add(0, int(t), pose, ranges)
    expect = np.full(cov.first.shape[1:], np.iinfo(np.int32).max, dtype=np.int32)
    for t in sorted(marks, reverse=True):
        expect[marks[t]] = t
    assert np.array_equal(cov.first[0], expect)
    assert (cov.first[0] < 40).sum() > 500
