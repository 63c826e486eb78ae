"""The open readings of the paper as settings (swarm/core/ias.py, swarm/core/settings.py):
each non-default reading changes the turn as its setting says, and the defaults are the
printed equations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.ias import (
    choose_turn,
    read_ranges,
    reflex,
    sample_pheromone,
    sample_points,
    steer,
    turn_of,
)
from swarm.core.maps import PheromoneMap, beam_angles
from swarm.core.settings import Settings, SettingsError, describe

pytestmark = pytest.mark.unit

# the printed equations: the defaults but for the calibrated steering
S = Settings(steering="jump", turn_profile="jump")
ANGLES = beam_angles(S)
READINGS = ("read_point", "read_margin", "steering", "turn_profile", "reflex_distance",
            "reflex_cone", "reflex_rate", "choice")


def wall_ahead(distance: float) -> np.ndarray:
    """Ranges of a scan with a wall `distance` ahead over the front 20 degrees, open elsewhere."""
    ranges = np.full(ANGLES.size, S.laser_range)
    ranges[np.abs(ANGLES) <= math.radians(10)] = distance
    return ranges


def read_distances(settings: Settings, ranges: np.ndarray) -> np.ndarray:
    pose = Pose2D(0.0, 0.0, 0.0)
    pts = sample_points(pose, ranges, ANGLES, settings)
    return np.hypot(pts[..., 0], pts[..., 1])


def test_every_reading_is_listed_with_its_meaning():
    rows = {name: (unit, doc) for name, _, unit, doc in describe()}
    for name in READINGS:
        assert name in rows and rows[name][1]
    assert rows["read_margin"][0] == "m" and rows["reflex_rate"][0] == "deg/s"


# -- read_point -------------------------------------------------------------------------

def test_margin_reads_short_of_a_wall_hit_and_rd_reads_through_it():
    ranges = wall_ahead(3.0)
    ahead = S.intervals // 2  # the interval just left of straight ahead
    hit = read_distances(S, ranges)
    margin = read_distances(S.replace(read_point="margin", read_margin=0.6), ranges)
    rd = read_distances(S.replace(read_point="rd"), ranges)
    np.testing.assert_allclose(hit[ahead], 3.0)
    np.testing.assert_allclose(margin[ahead], 2.4)
    np.testing.assert_allclose(rd[ahead], S.sense_radius)
    # beams that hit nothing are read at R_D in every reading
    np.testing.assert_allclose(margin[0], S.sense_radius)
    np.testing.assert_allclose(hit[0], S.sense_radius)


def test_margin_never_reads_behind_the_robot():
    ranges = wall_ahead(0.2)
    out = read_ranges(ranges, S.replace(read_point="margin", read_margin=0.6))
    assert out.min() == 0.0


def test_margin_reads_the_cell_before_the_wall_not_the_one_behind_it():
    pm = PheromoneMap(S)
    pose = Pose2D(0.0, 0.0, 0.0)
    # a deposited strip 2.2-2.6 m ahead; the wall at 3 m leaves the cells there untouched
    ix0, iy0 = (int(v) for v in pm.grid.cell_of(np.array((2.2, -1.0))))
    ix1, iy1 = (int(v) for v in pm.grid.cell_of(np.array((2.6, 1.0))))
    rows, cols, wx0, wy0 = pm.window(ix0, iy0, ix1, iy1)
    pm.grid.data[rows, cols][iy0 - wy0:iy1 - wy0 + 1, ix0 - wx0:ix1 - wx0 + 1] = 1.0
    ranges = wall_ahead(3.0)
    ahead = S.intervals // 2
    hit = sample_pheromone(pm, 0, pose, ranges, ANGLES, S)
    margin = sample_pheromone(pm, 0, pose, ranges, ANGLES,
                              S.replace(read_point="margin", read_margin=0.6))
    assert hit[ahead] == S.tau0
    assert margin[ahead] == 1.0


# -- steering ---------------------------------------------------------------------------

def test_rate_steering_spreads_the_turn_over_seconds():
    a = math.radians(60)
    jump = turn_of(a, S)
    rate = turn_of(a, S.replace(steering="rate"))
    assert jump == pytest.approx(S.gamma * a)
    assert rate == pytest.approx(S.gamma * a * S.dt)
    # at dt 0.1 s the same A* takes ten iterations to turn as far as one jump
    assert 10 * rate == pytest.approx(jump)
    assert turn_of(a, S.replace(steering="rate", dt=0.5)) == pytest.approx(5 * rate)


# -- choice -----------------------------------------------------------------------------

def test_argmax_picks_the_least_marked_interval_whatever_the_seed():
    rng = np.random.default_rng(3)
    tau = rng.uniform(0.6, 1.0, S.intervals)
    tau[37] = 0.1
    argmax = S.replace(choice="argmax")
    picks = {choose_turn(tau, np.random.default_rng(seed), argmax).index for seed in range(20)}
    assert picks == {37}
    draws = {choose_turn(tau, np.random.default_rng(seed), S).index for seed in range(20)}
    assert len(draws) > 1


# -- wall reflex ------------------------------------------------------------------------

def test_reflex_turns_away_from_a_wall_within_reflex_distance():
    on = S.replace(reflex_distance=1.0)
    ranges = wall_ahead(0.8)
    ranges[ANGLES < -math.radians(10)] = 1.5  # the right side is closed in
    turn = reflex(ranges, ANGLES, on)
    assert turn == pytest.approx(math.radians(on.reflex_rate) * on.dt)  # to the left
    turn = reflex(ranges[::-1].copy(), ANGLES, on)
    assert turn == pytest.approx(-math.radians(on.reflex_rate) * on.dt)


def test_reflex_is_quiet_beyond_its_distance_outside_its_cone_and_when_off():
    on = S.replace(reflex_distance=1.0)
    assert reflex(wall_ahead(1.2), ANGLES, on) is None
    side = np.full(ANGLES.size, S.laser_range)
    side[ANGLES > math.radians(45)] = 0.5  # a wall close on the left, outside the 30 deg cone
    assert reflex(side, ANGLES, on) is None
    assert reflex(wall_ahead(0.5), ANGLES, S) is None


# -- validation -------------------------------------------------------------------------

@pytest.mark.parametrize("name, value", [
    ("read_point", "behind"), ("steering", "smooth"), ("turn_profile", "curve"),
    ("choice", "max"), ("read_margin", -0.1), ("reflex_distance", -1.0),
    ("reflex_cone", 0.0), ("reflex_cone", 120.0), ("reflex_rate", -5.0),
    ("read_margin", math.nan), ("explored_measure", "seen"), ("mapped_threshold", 0.0),
    ("mapped_threshold", 1.5), ("merge_cost_ticks", -1), ("merge_cost_kbit_s", -2.0),
    ("merge_cost_kbit_s", math.inf),
])
def test_bad_readings_are_refused_naming_the_setting(name, value):
    with pytest.raises(SettingsError, match=f"setting '{name}'"):
        S.replace(**{name: value})


def test_readings_are_set_from_the_command_line():
    s = S.with_overrides(["read_point=margin", "read_margin=0.6", "steering=rate",
                          "turn_profile=arc", "reflex_distance=1.0", "choice=argmax"])
    assert (s.read_point, s.read_margin, s.steering, s.turn_profile, s.reflex_distance,
            s.choice) == ("margin", 0.6, "rate", "arc", 1.0, "argmax")
    s = S.with_overrides(["explored_measure=mapped", "mapped_threshold=0.25",
                          "merge_cost_ticks=5", "merge_cost_kbit_s=250"])
    assert (s.explored_measure, s.mapped_threshold, s.merge_cost_ticks,
            s.merge_cost_kbit_s) == ("mapped", 0.25, 5, 250.0)


# -- the defaults: the printed equations, steering as the calibration chose ---------------

def test_defaults_give_the_printed_readings_but_the_calibrated_steering():
    assert Settings() == S.replace(steering="rate", turn_profile="arc")
    assert (S.read_point, S.steering, S.turn_profile, S.reflex_distance, S.choice) == \
        ("hit", "jump", "jump", 0.0, "draw")
    assert (S.explored_measure, S.merge_cost_ticks, S.merge_cost_kbit_s) == ("visited", 0, 0.0)
    ranges = wall_ahead(3.0)
    assert read_ranges(ranges, S) is ranges
    assert reflex(wall_ahead(0.3), ANGLES, S) is None
    for a in (-1.2, 0.0, 0.7):
        assert wrap_angle(0.4 + turn_of(a, S)) == steer(0.4, a, S.gamma)


def test_defaults_give_the_same_choose_turn_on_a_fixed_input():
    tau = np.random.default_rng(11).uniform(0.0, 1.0, S.intervals)
    turns = [choose_turn(tau, np.random.default_rng(seed), S) for seed in range(4)]
    # the picks and angles of choose_turn before the readings were settings
    assert [t.index for t in turns] == [347, 47, 127, 216]
    assert [t.angle for t in turns] == [1.461713248545251, -1.1562806294462433,
                                        -0.4581489286485114, 0.3185225884889651]

