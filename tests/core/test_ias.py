"""IAS-SS steering (equations 1-2) and the uniform strategy (swarm/ias.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import stats

from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.ias import (
    choose_turn,
    draw_index,
    interval_angles,
    sample_pheromone,
    sample_points,
    steer,
    subset_sizes,
    uniform_turn,
)
from swarm.core.maps import PheromoneMap, beam_angles
from swarm.core.settings import Settings

pytestmark = pytest.mark.unit

S = Settings()
N = S.intervals  # 360
NU, NV = 108, 36  # 30 % and 10 % of S


def test_subset_sizes_are_30_and_10_percent():
    assert subset_sizes(N, S) == (NU, NV)
    assert subset_sizes(10, S) == (3, 1)


def test_interval_angles_split_the_front_half_evenly():
    a = interval_angles(N)
    width = math.pi / N
    assert a.size == N
    assert a[0] == pytest.approx(-math.pi / 2 + width / 2)
    assert a[-1] == pytest.approx(math.pi / 2 - width / 2)
    np.testing.assert_allclose(np.diff(a), width)


taus = arrays(np.float64, N, elements=st.floats(0.0, 1.0))


@hsettings(max_examples=50, deadline=None)
@given(taus, st.integers(0, 2**32 - 1))
def test_choose_turn_picks_from_u_or_v_with_equation_1(tau, seed):
    turn = choose_turn(tau, np.random.default_rng(seed), S)
    u, v = turn.u.tolist(), turn.v.tolist()
    assert len(u) == NU and len(v) == NV
    assert len(set(u) | set(v)) == NU + NV  # no repeats, U and V disjoint
    assert turn.index in set(u) | set(v)
    assert turn.angle == interval_angles(N)[turn.index]
    # U holds the lowest-tau intervals
    rest = np.setdiff1d(np.arange(N), u)
    assert tau[u].max() <= tau[rest].min()
    # equation 1
    cand = np.concatenate([turn.u, turn.v])
    w = 1.0 - tau[cand]
    if w.sum() > 0:
        np.testing.assert_allclose(turn.p, w / w.sum(), rtol=1e-12)
    np.testing.assert_allclose(turn.p.sum(), 1.0)


def draw_tau() -> np.ndarray:
    """108 distinct low values (U) and one common high value for the rest, so that the sum
    in equation 1 is the same whatever V is drawn."""
    rng = np.random.default_rng(3)
    tau = np.full(N, 0.5)
    low = rng.permutation(N)[:NU]
    tau[low] = np.linspace(0.0, 0.45, NU)
    return tau


def chosen_counts(tau: np.ndarray, draws: int, seed: int) -> tuple[np.ndarray, list]:
    rng = np.random.default_rng(seed)
    counts = np.zeros(N, dtype=np.int64)
    turns = []
    for _ in range(draws):
        turn = choose_turn(tau, rng, S)
        counts[turn.index] += 1
        turns.append(turn)
    return counts, turns


@pytest.fixture(scope="module")
def ias_draws():
    tau = draw_tau()
    counts, turns = chosen_counts(tau, 12_000, seed=11)
    return tau, counts, turns


def binned(tau: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Observed counts per U interval plus one bin for all the rest."""
    u = np.argsort(tau, kind="stable")[:NU]
    rest = np.setdiff1d(np.arange(N), u)
    return u, np.concatenate([counts[u], [counts[rest].sum()]])


def expected_p(tau: np.ndarray, weight) -> np.ndarray:
    """Equation 1 marginalised over V for draw_tau(): a rest interval is in V with
    probability NV / (N - NU), and the sum over U u V does not depend on V."""
    u = np.argsort(tau, kind="stable")[:NU]
    rest_w = weight(tau[np.setdiff1d(np.arange(N), u)][0])
    z = weight(tau[u]).sum() + NV * rest_w
    return np.concatenate([weight(tau[u]) / z, [NV * rest_w / z]])


def test_chosen_frequencies_follow_equation_1(ias_draws):
    tau, counts, _ = ias_draws
    _, obs = binned(tau, counts)
    p = expected_p(tau, lambda t: 1.0 - np.asarray(t))
    assert p.sum() == pytest.approx(1.0)
    res = stats.chisquare(obs, p * obs.sum())
    assert res.pvalue > 1e-3


@pytest.mark.parametrize("wrong", [
    lambda t: np.ones_like(np.asarray(t, dtype=float)),  # uniform over U u V
    lambda t: (1.0 - np.asarray(t)) ** 2,  # too strongly repelled
])
def test_a_wrong_probability_is_rejected(ias_draws, wrong):
    """Control: the chi-square test above tells equation 1 from near misses."""
    tau, counts, _ = ias_draws
    _, obs = binned(tau, counts)
    p = expected_p(tau, wrong)
    assert stats.chisquare(obs, p * obs.sum()).pvalue < 1e-6


def test_v_is_drawn_uniformly_from_the_rest(ias_draws):
    tau, _, turns = ias_draws
    u = np.argsort(tau, kind="stable")[:NU]
    rest = np.setdiff1d(np.arange(N), u)
    hits = np.zeros(N, dtype=np.int64)
    for turn in turns[:5000]:
        hits[turn.v] += 1
    assert hits[u].sum() == 0
    # each rest interval is in V with probability NV / (N - NU); counts are nearly
    # binomial, and a chi-square on them has the right scale for this check
    res = stats.chisquare(hits[rest])
    assert res.pvalue > 1e-3


def test_choose_turn_is_reproducible_from_the_seed():
    tau = draw_tau()
    a = [choose_turn(tau, np.random.default_rng(5), S).index for _ in range(3)]
    assert len(set(a)) == 1
    r1, r2 = np.random.default_rng(9), np.random.default_rng(9)
    assert [choose_turn(tau, r1, S).index for _ in range(50)] == \
        [choose_turn(tau, r2, S).index for _ in range(50)]


def test_all_saturated_pheromone_falls_back_to_uniform_over_u_and_v():
    turn = choose_turn(np.ones(N), np.random.default_rng(0), S)
    np.testing.assert_allclose(turn.p, 1.0 / (NU + NV))


@hsettings(deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi / 2, math.pi / 2),
       st.floats(0.0, 1.0))
def test_steer_is_equation_2_wrapped(heading, a, gamma):
    out = steer(heading, a, gamma)
    assert -math.pi <= out <= math.pi
    assert abs(wrap_angle(out - (heading + gamma * a))) < 1e-12


def test_steer_hand_values():
    assert steer(0.0, math.pi / 2, 0.5) == pytest.approx(math.pi / 4)
    assert steer(3.0, 1.0, 0.5) == pytest.approx(3.5 - 2 * math.pi)


def test_uniform_strategy_is_uniform_over_the_intervals():
    rng = np.random.default_rng(21)
    counts = np.zeros(N, dtype=np.int64)
    for _ in range(18_000):
        turn = uniform_turn(rng, S)
        counts[turn.index] += 1
        assert turn.angle == interval_angles(N)[turn.index]
    assert stats.chisquare(counts).pvalue > 1e-3
    # control: the IAS-SS choices are far from uniform
    _, ias = chosen_counts(draw_tau(), 2000, seed=1)
    ias_counts = np.bincount([t.index for t in ias], minlength=N)
    assert stats.chisquare(ias_counts).pvalue < 1e-6


# -- sampling the pheromone -----------------------------------------------------------------

def test_sample_points_at_rd_or_at_the_nearer_hit():
    angles = beam_angles(S)
    pose = Pose2D(1.0, 2.0, 0.4)
    ranges = np.full(angles.size, S.laser_range)
    ranges[:90] = 3.0  # the right half sees a wall at 3 m
    pts = sample_points(pose, ranges, angles, S)
    assert pts.shape == (N, S.arc_samples, 2)
    dist = np.hypot(pts[..., 0] - pose.x, pts[..., 1] - pose.y)
    bearing = np.arctan2(pts[..., 1] - pose.y, pts[..., 0] - pose.x) - pose.theta
    body = np.vectorize(wrap_angle)(bearing)
    assert (np.abs(body) <= math.pi / 2 + 1e-12).all()
    np.testing.assert_allclose(dist[body < -0.01], 3.0)
    np.testing.assert_allclose(dist[body > 0.01], S.sense_radius)
    # the samples of an interval lie inside it
    width = math.pi / N
    lo = interval_angles(N)[:, None] - width / 2
    assert ((body >= lo - 1e-12) & (body <= lo + width + 1e-12)).all()


def test_sample_pheromone_reads_tau0_on_an_empty_map_and_sees_a_trail():
    angles = beam_angles(S)
    pm = PheromoneMap(S)
    pose = Pose2D(0.0, 0.0, 0.0)
    ranges = np.full(angles.size, S.laser_range)
    tau = sample_pheromone(pm, 0, pose, ranges, angles, S)
    np.testing.assert_array_equal(tau, np.full(N, S.tau0))
    # mark the cells 8 m straight ahead and to the left with a strong value
    for xy in ((S.sense_radius, 0.0), (0.0, S.sense_radius)):
        ix, iy = (int(v) for v in pm.grid.cell_of(np.array(xy)))
        rows, cols, wx0, wy0 = pm.window(ix - 3, iy - 3, ix + 3, iy + 3)
        vals = pm.grid.data[rows, cols]
        r0, c0 = iy - 3 - wy0, ix - 3 - wx0
        vals[r0:r0 + 7, c0:c0 + 7] = 1.0
    tau = sample_pheromone(pm, 0, pose, ranges, angles, S)
    assert tau[N // 2] == 1.0 and tau[N // 2 - 1] == 1.0  # straight ahead
    assert tau[-1] == 1.0  # +90 deg
    assert tau[0] == S.tau0  # -90 deg: untouched
    turn = choose_turn(tau, np.random.default_rng(0), S)
    assert turn.index not in (N // 2, N // 2 - 1, N - 1)


def test_draw_index_is_numpys_weighted_choice():
    """The turn's weighted draw is the same draw as Generator.choice(n, p=p), from the same
    uniform number, so runs are the same bit for bit as with numpy's checked form."""
    src = np.random.default_rng(7)
    mine, theirs = np.random.default_rng(1), np.random.default_rng(1)
    for i in range(3000):
        n = int(src.integers(1, 400))
        p = src.random(n)
        if i % 5 == 0:
            p[src.integers(0, n, size=n // 2)] = 0.0  # zero weights, as clipped 1 - tau gives
        if p.sum() == 0:
            continue
        p /= p.sum()
        assert draw_index(p, mine) == theirs.choice(n, p=p)
    assert mine.bit_generator.state == theirs.bit_generator.state
