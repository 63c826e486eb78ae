"""The world's sensor models (swarm/core/sensing.py): rendezvous within the radio radius,
its ranges and body-frame bearings, radio links, noise drawn reproducibly from the seed,
and odometry in each robot's own map frame. The conventions are checked against the
integration's `frame_transform`, which turns one rendezvous into T(M_i <- M_j)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.integration import frame_transform
from swarm.core.messages import Neighbour
from swarm.core.sensing import Odometry, radio_links, rendezvous

pytestmark = pytest.mark.unit

coord = st.floats(-30.0, 30.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False, exclude_max=True)
poses = st.builds(Pose2D, coord, coord, angle)

# four robots: 0-1 3 m apart, 2 within 8 m of 1 only (8.5 m from 0), 3 far from all
POSES = {0: Pose2D(0.0, 0.0, 0.0), 1: Pose2D(3.0, 0.0, math.pi / 2),
         2: Pose2D(6.0, 6.0, -1.0), 3: Pose2D(40.0, 40.0, 0.3)}
ALL = set(POSES)


def close(a: Pose2D, b: Pose2D, tol: float = 1e-9) -> bool:
    return (abs(a.x - b.x) < tol and abs(a.y - b.y) < tol
            and abs(wrap_angle(a.theta - b.theta)) < tol)


# -- rendezvous -----------------------------------------------------------------------------

def test_robots_in_range_see_each_other_with_range_and_bearing():
    nbs = rendezvous(POSES, ALL, 8.0)
    assert sorted(nbs) == [0, 1, 2, 3]
    assert [n.robot for n in nbs[0]] == [1]
    assert [n.robot for n in nbs[1]] == [0, 2]  # ascending id
    assert [n.robot for n in nbs[2]] == [1]
    assert nbs[3] == ()  # far from everyone: alive, but nobody in range
    (n01,) = nbs[0]
    assert n01.range == pytest.approx(3.0) and n01.bearing == pytest.approx(0.0)
    # robot 1 faces +y; robot 0, at -x from it, is on its left: +pi/2 in its body frame
    n10 = nbs[1][0]
    assert n10.range == pytest.approx(3.0) and n10.bearing == pytest.approx(math.pi / 2)
    n12 = nbs[1][1]
    assert n12.range == pytest.approx(math.sqrt(45.0))
    assert n12.bearing == pytest.approx(math.atan2(6.0, 3.0) - math.pi / 2)
    n21 = nbs[2][0]  # robot 2 faces -1 rad; robot 1 is at (-3, -6) from it
    assert n21.range == n12.range
    assert n21.bearing == pytest.approx(wrap_angle(math.atan2(-6.0, -3.0) + 1.0))


def test_the_radius_is_inclusive():
    pair = {0: Pose2D(0.0, 0.0, 0.0), 1: Pose2D(8.0, 0.0, 0.0)}
    assert [n.robot for n in rendezvous(pair, {0, 1}, 8.0)[0]] == [1]
    assert rendezvous(pair, {0, 1}, 7.999) == {0: (), 1: ()}
    assert rendezvous(pair, {0, 1}, 0.0) == {0: (), 1: ()}
    assert radio_links(pair, {0, 1}, 8.0) == [(0, 1)]
    assert radio_links(pair, {0, 1}, 7.999) == []


def test_dead_robots_neither_sense_nor_are_sensed():
    nbs = rendezvous(POSES, {0, 2, 3}, 8.0)
    assert sorted(nbs) == [0, 2, 3], "no entry for the dead robot 1"
    assert nbs[0] == () and nbs[2] == ()  # their only neighbour was robot 1
    assert radio_links(POSES, {0, 2, 3}, 8.0) == []
    # an id alive but without a pose (not in the world) is ignored too
    assert sorted(rendezvous(POSES, ALL | {9}, 8.0)) == [0, 1, 2, 3]


def test_radio_links_are_the_rendezvous_pairs():
    for radius in (2.0, 3.0, 8.0, 60.0):
        nbs = rendezvous(POSES, ALL, radius)
        pairs = sorted({(min(i, n.robot), max(i, n.robot)) for i, ns in nbs.items() for n in ns})
        assert radio_links(POSES, ALL, radius) == pairs
    assert radio_links(POSES, ALL, 60.0) == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]


@hsettings(deadline=None)
@given(poses, poses)
def test_the_bearing_points_at_the_peer_from_the_sensors_body(pi, pj):
    d = math.hypot(pj.x - pi.x, pj.y - pi.y)
    nbs = rendezvous({0: pi, 1: pj}, {0, 1}, 100.0)
    (a,), (b,) = nbs[0], nbs[1]
    assert a.robot == 1 and b.robot == 0
    assert a.range == b.range == pytest.approx(d)
    for n in (a, b):
        assert -math.pi <= n.bearing < math.pi
    # along the bearing in i's body frame, at range d, lies j (and the reverse)
    seen_j = pi.apply(np.array([d * math.cos(a.bearing), d * math.sin(a.bearing)]))
    seen_i = pj.apply(np.array([d * math.cos(b.bearing), d * math.sin(b.bearing)]))
    np.testing.assert_allclose(seen_j, [pj.x, pj.y], atol=1e-7)
    np.testing.assert_allclose(seen_i, [pi.x, pi.y], atol=1e-7)


@hsettings(deadline=None)
@given(poses, poses, poses, poses)
def test_a_rendezvous_gives_the_integration_the_true_frame_transform(si, sj, ti, tj):
    """Starts si, sj (the map frames M_i, M_j in W), current true poses ti, tj: odometry
    (noise off) and one exact rendezvous give frame_transform the true T(M_i <- M_j)."""
    oi, oj = Odometry(si), Odometry(sj)
    pi, pj = oi.update(ti), oj.update(tj)
    (nij,), (nji,) = (rendezvous({0: ti, 1: tj}, {0, 1}, 1e3)[k] for k in (0, 1))
    got = frame_transform(pi, pj, nij.range, nij.bearing, nji.bearing)
    assert close(got, si.inverse() * sj, 1e-6), (got, si.inverse() * sj)


def test_noise_off_draws_nothing():
    rng = np.random.default_rng(4)
    before = rng.bit_generator.state
    exact = rendezvous(POSES, ALL, 8.0)
    assert rendezvous(POSES, ALL, 8.0, rng, 0.0, 0.0) == exact
    assert rendezvous(POSES, ALL, 8.0, None, 0.5, 0.5) == exact  # no generator: no noise
    assert rng.bit_generator.state == before


def test_noise_is_reproducible_by_seed_and_drawn_in_a_fixed_order():
    def noisy(seed: int, poses=POSES):
        return rendezvous(poses, ALL, 8.0, np.random.default_rng(seed), 0.05, 0.02)

    exact = rendezvous(POSES, ALL, 8.0)
    a, b, c = noisy(7), noisy(7), noisy(8)
    assert a == b and a != c and a != exact
    # the dict's order does not matter: pairs are drawn by ascending ids
    assert noisy(7, dict(reversed(list(POSES.items())))) == a
    # a pair out of range draws nothing: moving robot 3 further changes no one's noise
    assert noisy(7, {**POSES, 3: Pose2D(90.0, -50.0, 0.0)}) == a
    # one range per pair, seen by both; bearings drawn for each side
    n01, n10 = a[0][0], a[1][0]
    assert n01.range == n10.range != exact[0][0].range
    assert n01.bearing != exact[0][0].bearing and n10.bearing != exact[1][0].bearing


def test_noise_has_the_asked_spread_and_never_a_negative_range():
    rng = np.random.default_rng(0)
    pair = {0: Pose2D(0.0, 0.0, 0.0), 1: Pose2D(2.0, 0.0, math.pi)}
    d_err, b_err = [], []
    for _ in range(3000):
        (n,) = rendezvous(pair, {0, 1}, 8.0, rng, 0.1, 0.05)[0]
        d_err.append(n.range - 2.0)
        b_err.append(wrap_angle(n.bearing - 0.0))
    assert abs(np.mean(d_err)) < 0.01 and np.std(d_err) == pytest.approx(0.1, rel=0.1)
    assert abs(np.mean(b_err)) < 0.005 and np.std(b_err) == pytest.approx(0.05, rel=0.1)
    near = {0: Pose2D(0.0, 0.0, 0.0), 1: Pose2D(0.01, 0.0, 0.0)}
    ranges = [rendezvous(near, {0, 1}, 8.0, rng, 1.0, 0.0)[0][0].range for _ in range(200)]
    assert min(ranges) == 0.0 and all(r >= 0.0 for r in ranges)  # clamped at zero


def test_neighbours_are_the_message_type():
    (n,) = rendezvous(POSES, {0, 1}, 8.0)[0]
    assert isinstance(n, Neighbour) and isinstance(n.range, float)


# -- odometry -------------------------------------------------------------------------------

def walk(n: int = 200) -> list[Pose2D]:
    """A curving walk in W from (5, 4), heading 0.3."""
    out, p = [], Pose2D(5.0, 4.0, 0.3)
    for t in range(n):
        p = p * Pose2D(0.05, 0.0, 0.02 * math.sin(t / 15))
        out.append(p)
    return out


def test_odometry_without_noise_is_the_pose_in_the_own_frame():
    start = Pose2D(5.0, 4.0, 0.3)
    odo = Odometry(start)
    assert close(odo.update(start), Pose2D(0.0, 0.0, 0.0))  # the frame's origin: the start
    for p in walk():
        est = odo.update(p)
        assert close(est, start.inverse() * p)
        assert close(start * est, p)  # back in W: the true pose
    assert odo.estimate == est and odo.last_true == p


def test_noisy_odometry_is_exact_at_first_then_drifts_reproducibly():
    start = Pose2D(5.0, 4.0, 0.3)

    def run(seed: int, noise: float) -> list[Pose2D]:
        odo, rng = Odometry(start), np.random.default_rng(seed)
        first = odo.update(start, rng, noise)
        assert close(first, Pose2D(0.0, 0.0, 0.0)), "no increment yet: nothing to err"
        return [odo.update(p, rng, noise) for p in walk()]

    a, b, c = run(1, 0.05), run(1, 0.05), run(2, 0.05)
    assert a == b and a != c
    truth = [start.inverse() * p for p in walk()]
    err = [math.hypot(e.x - t.x, e.y - t.y) for e, t in zip(a, truth, strict=True)]
    assert err[-1] > 1e-4, "noise on: the estimate drifts"
    assert err[-1] < 0.1 * 0.05 * len(truth), "the drift is of the noise's size"
    # more noise drifts more (over seeds)
    def final(noise):
        return np.mean([math.hypot(run(s, noise)[-1].x - truth[-1].x,
                                   run(s, noise)[-1].y - truth[-1].y) for s in range(8)])
    assert final(0.2) > final(0.02)


def test_noisy_odometry_of_a_robot_that_does_not_move_stays_put():
    start = Pose2D(1.0, 2.0, -0.5)
    odo, rng = Odometry(start), np.random.default_rng(3)
    odo.update(start, rng, 0.3)
    for _ in range(50):
        est = odo.update(start, rng, 0.3)
    assert close(est, Pose2D(0.0, 0.0, 0.0), 1e-9), "the noise is relative to the motion"


def test_zero_noise_with_a_generator_is_exact_and_draws_nothing():
    start = Pose2D(5.0, 4.0, 0.3)
    odo, rng = Odometry(start), np.random.default_rng(5)
    before = rng.bit_generator.state
    for p in walk(30):
        assert close(odo.update(p, rng, 0.0), start.inverse() * p)
    assert rng.bit_generator.state == before


def _rendezvous_pair_by_pair(poses, alive, radius, rng=None, range_noise=0.0,
                             bearing_noise=0.0):
    """The plain form of `rendezvous`: each pair's figures by `wrap_angle`, sorted at the end."""
    ids = sorted(k for k in poses if k in alive)
    out = {k: [] for k in ids}
    for a_i, i in enumerate(ids):
        for j in ids[a_i + 1:]:
            pi, pj = poses[i], poses[j]
            dx, dy = pj.x - pi.x, pj.y - pi.y
            d = math.hypot(dx, dy)
            if d > radius:
                continue
            b_ij = wrap_angle(math.atan2(dy, dx) - pi.theta)
            b_ji = wrap_angle(math.atan2(-dy, -dx) - pj.theta)
            if rng is not None and (range_noise > 0 or bearing_noise > 0):
                d = max(0.0, d + rng.normal(0.0, range_noise))
                b_ij = wrap_angle(b_ij + rng.normal(0.0, bearing_noise))
                b_ji = wrap_angle(b_ji + rng.normal(0.0, bearing_noise))
            out[i].append(Neighbour(j, d, b_ij))
            out[j].append(Neighbour(i, d, b_ji))
    links = [(i, j) for a, i in enumerate(ids) for j in ids[a + 1:]
             if math.hypot(poses[j].x - poses[i].x, poses[j].y - poses[i].y) <= radius]
    return {k: tuple(sorted(v, key=lambda n: n.robot)) for k, v in out.items()}, links


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_rendezvous_gives_the_bits_of_the_pair_by_pair_form(noise):
    """The swarm's rendezvous and radio links, bit for bit those of the plain per-pair
    form (ranges, bearings, order, noise drawn in the same order) on crowded random poses,
    headings on the wrap boundary among them."""
    rng = np.random.default_rng(11)
    for trial in range(20):
        n = int(rng.integers(2, 40))
        poses = {int(k): Pose2D(float(rng.uniform(-10, 10)), float(rng.uniform(-10, 10)),
                                float(rng.choice([-math.pi, math.pi, rng.uniform(-4, 4)])))
                 for k in rng.permutation(60)[:n]}
        alive = {k for k in poses if rng.random() < 0.9}
        got = rendezvous(poses, alive, 8.0, np.random.default_rng(trial), noise, noise)
        want, links = _rendezvous_pair_by_pair(poses, alive, 8.0, np.random.default_rng(trial),
                                               noise, noise)
        assert list(got) == list(want)
        for k in want:
            assert [(m.robot, m.range, m.bearing) for m in got[k]] == \
                [(m.robot, m.range, m.bearing) for m in want[k]], (trial, k)
        assert radio_links(poses, alive, 8.0) == links
