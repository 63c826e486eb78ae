"""World files, ground-truth raster, ray casting, the text picture (swarm/core/world.py).
The PNG pictures are tests/runlog/test_render.py's; the import boundary is tests/test_imports.py's."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import ndimage

from swarm.core.world import (
    GroundTruth,
    World,
    WorldError,
    builtin_worlds,
    load_world,
    parse_world,
    rasterise,
    ray_cast,
    world_text,
)

pytestmark = pytest.mark.unit

GOOD = """\
name = "test"
width = 30.0
height = 20.0
sectors = [6, 4]
start = [0.5, 14.5, 9.5, 19.5]
walls = [
  [10.0, 0.0, 10.0, 8.0],
  [20.0, 5.0, 25.0, 5.0],
]
"""


def with_line(key: str, line: str | None) -> str:
    """GOOD with the line that sets `key` replaced (or removed when line is None)."""
    out = []
    skipping = False
    for ln in GOOD.splitlines():
        if skipping:
            skipping = not ln.startswith("]")
            continue
        if ln.startswith(f"{key} ="):
            skipping = ln.rstrip().endswith("[")
            if line is not None:
                out.append(line)
            continue
        out.append(ln)
    return "\n".join(out) + "\n"


def refused(text: str, field: str) -> WorldError:
    with pytest.raises(WorldError) as info:
        parse_world(text, "bad.toml")
    err = info.value
    assert err.path == "bad.toml"
    assert err.field == field
    assert str(err).startswith(f"bad.toml: field '{field}': ")
    assert err.reason and err.reason in str(err)
    return err


# --- parsing -----------------------------------------------------------------------------


def test_parse_good_world():
    w = parse_world(GOOD, "good.toml")
    assert w.name == "test"
    assert (w.width, w.height) == (30.0, 20.0)
    assert w.sectors == (6, 4) and w.n_sectors == 24
    assert w.start == (0.5, 14.5, 9.5, 19.5)
    assert w.walls.shape == (2, 4) and w.walls.dtype == np.float64
    np.testing.assert_array_equal(w.walls[1], [20.0, 5.0, 25.0, 5.0])
    assert w.source == GOOD
    assert w.boundary.shape == (4, 4)
    assert w.all_walls.shape == (6, 4)
    np.testing.assert_array_equal(w.all_walls[4:], w.walls)


def test_integers_are_numbers_and_walls_optional():
    w = parse_world(with_line("walls", None).replace("width = 30.0", "width = 30"), "x.toml")
    assert w.width == 30.0 and isinstance(w.width, float)
    assert w.walls.shape == (0, 4) and w.walls.dtype == np.float64


def test_world_is_immutable():
    w = parse_world(GOOD)
    with pytest.raises(ValueError):
        w.walls[0, 0] = 3.0
    with pytest.raises(AttributeError):
        w.width = 3.0  # type: ignore[misc]


def test_world_equality_and_hash():
    a, b = parse_world(GOOD), parse_world("# comment\n" + GOOD)
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    c = parse_world(GOOD.replace("25.0, 5.0]", "26.0, 5.0]"))
    assert a != c
    assert a != "not a world"


def test_syntax_error_names_the_line():
    err = refused(GOOD + "width = = 3\n", "(syntax)")
    assert "line 10" in err.reason


@pytest.mark.parametrize("key", ["name", "width", "height", "sectors", "start"])
def test_missing_field(key):
    err = refused(with_line(key, None), key)
    assert "missing" in err.reason


def test_unknown_field():
    err = refused(GOOD + "colour = 'red'\n", "colour")
    assert "unknown field" in err.reason and "walls" in err.reason


@pytest.mark.parametrize("value", ['"30"', "[30.0]", "{a = 1}"])
def test_width_wrong_type(value):
    err = refused(with_line("width", f"width = {value}"), "width")
    assert "expected a number" in err.reason


def test_bool_is_not_a_number():
    err = refused(with_line("height", "height = true"), "height")
    assert "expected a number, got bool" in err.reason


@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
def test_non_finite_number(value):
    err = refused(with_line("width", f"width = {value}"), "width")
    assert "finite" in err.reason


def test_non_finite_in_start():
    err = refused(with_line("start", "start = [0.5, nan, 9.5, 19.5]"), "start[1]")
    assert "finite" in err.reason


@pytest.mark.parametrize("key", ["width", "height"])
@pytest.mark.parametrize("value", ["0.0", "-3.0"])
def test_size_not_positive(key, value):
    err = refused(with_line(key, f"{key} = {value}"), key)
    assert "> 0" in err.reason


@pytest.mark.parametrize("value", ["[6]", "[6, 4, 1]", "[6.0, 4]", "[true, 4]", '"6x4"'])
def test_sectors_not_two_ints(value):
    err = refused(with_line("sectors", f"sectors = {value}"), "sectors")
    assert "two integers" in err.reason


@pytest.mark.parametrize("value", ["[0, 4]", "[6, -1]"])
def test_sectors_not_positive(value):
    err = refused(with_line("sectors", f"sectors = {value}"), "sectors")
    assert "> 0" in err.reason


@pytest.mark.parametrize("value", ["[0.5, 14.5, 9.5]", "0.5", "[]"])
def test_start_not_four_numbers(value):
    err = refused(with_line("start", f"start = {value}"), "start")
    assert "expected 4 numbers" in err.reason


def test_start_element_wrong_type():
    err = refused(with_line("start", 'start = [0.5, "a", 9.5, 19.5]'), "start[1]")
    assert "expected a number, got str" in err.reason


@pytest.mark.parametrize("value", ["[9.5, 14.5, 0.5, 19.5]", "[0.5, 14.5, 0.5, 19.5]"])
def test_start_empty_region(value):
    err = refused(with_line("start", f"start = {value}"), "start")
    assert "x0 < x1" in err.reason


def test_start_outside_world():
    err = refused(with_line("start", "start = [0.5, 14.5, 9.5, 20.5]"), "start")
    assert "not inside the 30.0 x 20.0 m world" in err.reason


def test_walls_not_a_list():
    err = refused(with_line("walls", 'walls = "none"'), "walls")
    assert "list of segments" in err.reason


def test_wall_not_four_numbers():
    err = refused(GOOD.replace("[20.0, 5.0, 25.0, 5.0]", "[20.0, 5.0, 25.0]"), "walls[1]")
    assert "expected 4 numbers" in err.reason and "3 items" in err.reason


def test_wall_element_wrong_type():
    err = refused(GOOD.replace("[20.0, 5.0, 25.0, 5.0]", "[20.0, 5.0, false, 5.0]"), "walls[1][2]")
    assert "expected a number, got bool" in err.reason


def test_zero_length_wall():
    err = refused(GOOD.replace("[20.0, 5.0, 25.0, 5.0]", "[20.0, 5.0, 20.0, 5.0]"), "walls[1]")
    assert "zero-length" in err.reason


def test_wall_outside_world():
    err = refused(GOOD.replace("[20.0, 5.0, 25.0, 5.0]", "[20.0, 2.0, 31.0, 2.0]"), "walls[1]")
    assert str(err) == (
        "bad.toml: field 'walls[1]': segment end (31.0, 2.0) lies outside the 30.0 x 20.0 m world"
    )


@pytest.mark.parametrize("value", ['""', '"   "'])
def test_name_empty(value):
    err = refused(with_line("name", f"name = {value}"), "name")
    assert "empty" in err.reason


def test_name_not_a_string():
    err = refused(with_line("name", "name = 3"), "name")
    assert "expected a string" in err.reason


# --- loading -------------------------------------------------------------------------


def test_builtin_worlds_load():
    assert {"empty", "rooms1", "rooms2"} <= set(builtin_worlds())
    for name in builtin_worlds():
        w = load_world(name)
        assert w.name == name
        if not name.startswith("office"):  # the held-out floor plans have their own sizes
            assert (w.width, w.height, w.sectors) == (30.0, 20.0, (6, 4))
        assert name in w.source
    assert len(load_world("empty").walls) == 0
    assert len(load_world("rooms1").walls) >= 8 and len(load_world("rooms2").walls) >= 8
    assert not np.array_equal(load_world("rooms1").walls, load_world("rooms2").walls)


def test_load_from_path(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text(GOOD)
    assert load_world(str(p)) == parse_world(GOOD)
    p.write_text(GOOD.replace("[20.0, 5.0, 25.0, 5.0]", "[20.0, 5.0, 20.0, 5.0]"))
    with pytest.raises(WorldError) as info:
        load_world(str(p))
    assert info.value.path == str(p) and str(p) in str(info.value)


def test_unknown_world_name_lists_builtins():
    with pytest.raises(WorldError) as info:
        load_world("rooms9")
    msg = str(info.value)
    assert msg.startswith("rooms9: ") and ", ".join(builtin_worlds()) in msg


def test_missing_file():
    with pytest.raises(WorldError) as info:
        load_world("/nonexistent/rooms9.toml")
    assert "no such file" in str(info.value)


# --- sectors -------------------------------------------------------------------------


def test_sector_of_known_points():
    w = load_world("rooms1")
    pts = np.array(
        [[0.0, 0.0], [4.99, 0.1], [5.0, 0.1], [29.9, 0.1], [0.1, 5.0], [30.0, 20.0], [17.0, 12.0]]
    )
    np.testing.assert_array_equal(w.sector_of(pts), [0, 0, 1, 5, 6, 23, 15])
    out = np.array([[-0.01, 1.0], [30.01, 1.0], [1.0, -1e-9], [1.0, 20.5], [np.nan, 1.0]])
    np.testing.assert_array_equal(w.sector_of(out), [-1] * 5)
    assert w.sector_of(np.zeros((3, 2, 2))).shape == (3, 2)


def test_sector_bounds():
    w = load_world("rooms1")
    assert w.sector_bounds(0) == (0.0, 0.0, 5.0, 5.0)
    assert w.sector_bounds(7) == (5.0, 5.0, 10.0, 10.0)
    assert w.sector_bounds(23) == (25.0, 15.0, 30.0, 20.0)
    area = sum((b[2] - b[0]) * (b[3] - b[1]) for b in map(w.sector_bounds, range(24)))
    assert area == pytest.approx(600.0)
    with pytest.raises(IndexError):
        w.sector_bounds(24)


@settings(max_examples=200, deadline=None)
@given(
    cols=st.integers(1, 9),
    rows=st.integers(1, 9),
    w=st.floats(0.5, 100.0),
    h=st.floats(0.5, 100.0),
    fx=st.floats(0.0, 1.0),
    fy=st.floats(0.0, 1.0),
)
def test_sector_of_contains_point(cols, rows, w, h, fx, fy):
    world = World("h", w, h, (cols, rows), (0.0, 0.0, w, h), np.zeros((0, 4)))
    p = np.array([fx * w, fy * h])
    s = int(world.sector_of(p))
    assert 0 <= s < cols * rows
    x0, y0, x1, y1 = world.sector_bounds(s)
    eps = 1e-9 * max(w, h)
    assert x0 - eps <= p[0] <= x1 + eps and y0 - eps <= p[1] <= y1 + eps
    assert world.sector_of(p + [w * 1.01 + 0.1, 0.0]) == -1


# --- raster --------------------------------------------------------------------------


def test_rasterise_shape_and_boundary():
    w = load_world("empty")
    gt = rasterise(w, 0.1)
    assert isinstance(gt, GroundTruth)
    assert gt.occupied.shape == (200, 300) and gt.occupied.dtype == bool
    assert gt.occupied[0].all() and gt.occupied[-1].all()
    assert gt.occupied[:, 0].all() and gt.occupied[:, -1].all()
    assert not gt.occupied[1:-1, 1:-1].any()
    np.testing.assert_array_equal(gt.free, ~gt.occupied)
    assert gt.sector[0, 0] == 0 and gt.sector[-1, -1] == 23 and gt.sector[0, 299] == 5
    assert gt.sector[100, 150] == int(w.sector_of(np.array([15.05, 10.05])))
    assert (gt.sector >= 0).all()


def test_rasterise_interior_wall_cells():
    gt = rasterise(parse_world(GOOD), 0.1)
    # wall x = 10, y 0..8 lies on the line x = 10.0: the cell [10.0, 10.1) holds it
    col = gt.occupied[:, 100]
    assert col[:81].all() and not col[82:-1].any()
    assert not gt.occupied[1:80, 99].any() and not gt.occupied[1:80, 101].any()
    # wall y = 5, x 20..25
    assert gt.occupied[50, 200:251].all() and not gt.occupied[50, 252:299].any()
    assert not gt.occupied[49, 201:250].any()


def _closed_cells_meeting(seg, cell, cols, rows):
    """Reference: cells whose closed square meets the segment (Liang-Barsky per cell)."""
    x0, y0, x1, y1 = seg
    out = set()
    for iy in range(rows):
        for ix in range(cols):
            t0, t1 = 0.0, 1.0
            ok = True
            for p, q in (
                (-(x1 - x0), x0 - ix * cell),
                (x1 - x0, (ix + 1) * cell - x0),
                (-(y1 - y0), y0 - iy * cell),
                (y1 - y0, (iy + 1) * cell - y0),
            ):
                if p == 0.0:
                    if q < -1e-12:
                        ok = False
                elif p < 0:
                    t0 = max(t0, q / p)
                else:
                    t1 = min(t1, q / p)
            if ok and t0 <= t1 + 1e-12:
                out.add((ix, iy))
    return out


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.5, 3.5), min_size=4, max_size=4))
@example([1.0, 1.0, 2.0, 1.4999999999999996])  # an end just below a grid line
@example([0.5, 0.5, 3.5, 3.5])  # through cell corners
def test_rasterise_marks_exactly_the_crossed_cells(c):
    if math.hypot(c[2] - c[0], c[3] - c[1]) < 1e-3:
        return
    cell = 0.25  # the boundary ring is cells 0 and 15, which the wall never reaches
    world = World("r", 4.0, 4.0, (1, 1), (0.0, 0.0, 1.0, 1.0), np.array([c]))
    occ = rasterise(world, cell).occupied.copy()
    occ[[0, -1], :] = False
    occ[:, [0, -1]] = False
    marked = {(int(ix), int(iy)) for iy, ix in zip(*np.nonzero(occ), strict=True)}
    # every point of the segment lies in a marked cell: the two ends exactly, and samples
    # along it except those within rounding of a grid line
    t = np.linspace(0.0, 1.0, 4001)
    gx = ((1 - t) * c[0] + t * c[2]) / cell
    gy = ((1 - t) * c[1] + t * c[3]) / cell
    clear = (np.abs(gx - np.round(gx)) > 1e-9) & (np.abs(gy - np.round(gy)) > 1e-9)
    clear[[0, -1]] = True
    ix, iy = np.floor(gx[clear]).astype(int), np.floor(gy[clear]).astype(int)
    assert set(zip(ix.tolist(), iy.tolist(), strict=True)) <= marked
    # and every marked cell touches the segment
    assert marked <= _closed_cells_meeting(c, cell, 16, 16)


def test_rasterise_odd_cell_size_and_lookup():
    w = parse_world(GOOD)
    gt = rasterise(w, 0.7)
    assert gt.shape == (math.ceil(20 / 0.7), math.ceil(30 / 0.7))
    assert gt.occupied[:, -1].all() and gt.occupied[-1, :].all()
    occ, inside = gt.lookup(np.array([[10.0, 4.0], [12.0, 15.0], [30.0, 20.0], [31.0, 1.0]]))
    np.testing.assert_array_equal(occ, [True, False, True, False])
    np.testing.assert_array_equal(inside, [True, True, True, False])


def test_rasterise_rejects_bad_cell():
    with pytest.raises(ValueError):
        rasterise(load_world("empty"), 0.0)


# --- connectivity of the built-in worlds ----------------------------------------------

ROBOT_RADIUS = 0.22  # [m]


def reachable_sectors(world: World, cell: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Flood fill of the configuration space from the start region.

    Returns (sectors with reachable free space, sectors whose free space is all reachable).
    Walls are dilated by the robot radius plus a cell, so the check is conservative.
    """
    gt = rasterise(world, cell)
    r = math.ceil(ROBOT_RADIUS / cell) + 1
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    blocked = ndimage.binary_dilation(gt.occupied, structure=xx**2 + yy**2 <= r * r)
    labels, _ = ndimage.label(~blocked)
    x0, y0, x1, y1 = world.start
    cx = (np.arange(gt.shape[1]) + 0.5) * cell
    cy = (np.arange(gt.shape[0]) + 0.5) * cell
    in_start = ((cy >= y0) & (cy <= y1))[:, None] & ((cx >= x0) & (cx <= x1))[None, :]
    start_labels = np.unique(labels[in_start & ~blocked])
    reach = np.isin(labels, start_labels[start_labels > 0])
    free = ~blocked
    some = np.array([(reach & (gt.sector == s)).any() for s in range(world.n_sectors)])
    every = np.array([not (free & ~reach & (gt.sector == s)).any() for s in range(world.n_sectors)])
    return some, every


@pytest.mark.parametrize("name", builtin_worlds())
def test_builtin_world_is_connected(name):
    some, every = reachable_sectors(load_world(name))
    assert some.all(), f"sectors with no reachable free space: {np.flatnonzero(~some)}"
    assert every.all(), f"sectors with unreachable pockets: {np.flatnonzero(~every)}"


def test_connectivity_check_finds_a_closed_room():
    w = load_world("rooms1")
    # close the doorway B-C: room C (sectors 16, 17, 22, 23) is then shut off
    closed = World(
        w.name,
        w.width,
        w.height,
        w.sectors,
        w.start,
        np.vstack([w.walls, [[20.0, 11.0, 20.0, 14.0]]]),
    )
    some, every = reachable_sectors(closed)
    assert set(np.flatnonzero(~some)) == {16, 17, 22, 23}
    assert not every[16]


def test_builtin_doorways_pass_a_robot():
    """Doorways (gaps between two walls on one line) are 1.2-1.5 m wide."""
    for name in ("rooms1", "rooms2"):
        walls = load_world(name).walls
        gaps = []
        for a in walls:
            for b in walls:
                for axis in (0, 1):  # 0: both vertical on one x; 1: both horizontal on one y
                    if not (a[axis] == a[axis + 2] == b[axis] == b[axis + 2]):
                        continue
                    along = 1 - axis
                    gap = min(b[along], b[along + 2]) - max(a[along], a[along + 2])
                    if 0.0 < gap < 3.0:
                        gaps.append(round(gap, 9))
        assert len(gaps) >= 6, name
        assert min(gaps) >= 1.2 and max(gaps) <= 1.5, (name, sorted(set(gaps)))


# --- ray casting ---------------------------------------------------------------------


def test_ray_cast_in_a_square():
    w = World("sq", 10.0, 10.0, (1, 1), (0.0, 0.0, 1.0, 1.0), np.zeros((0, 4)))
    o = np.array([[2.0, 3.0]] * 5)
    a = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4])
    d = ray_cast(w.all_walls, o, a, 100.0)
    np.testing.assert_allclose(d, [8.0, 7.0, 2.0, 3.0, 7.0 * math.sqrt(2)], atol=1e-12)
    np.testing.assert_allclose(ray_cast(w.all_walls, o, a, 2.5), [2.5, 2.5, 2.0, 2.5, 2.5])


def test_ray_cast_interior_wall_and_no_walls():
    walls = np.array([[5.0, 0.0, 5.0, 4.0]])
    o = np.array([[1.0, 1.0], [1.0, 5.0], [6.0, 1.0]])
    a = np.array([0.0, 0.0, 0.0])
    np.testing.assert_allclose(ray_cast(walls, o, a, 9.0), [4.0, 9.0, 9.0])
    np.testing.assert_allclose(ray_cast(np.zeros((0, 4)), o, a, 9.0), [9.0] * 3)
    assert ray_cast(walls, np.zeros((0, 2)), np.zeros(0), 9.0).shape == (0,)


def test_ray_cast_through_wall_joint_does_not_leak():
    # two walls meeting at (5, 5); a ray aimed exactly at the joint
    walls = np.array([[5.0, 0.0, 5.0, 5.0], [5.0, 5.0, 5.0, 10.0]])
    d = ray_cast(walls, np.array([[0.0, 0.0]]), np.array([math.pi / 4]), 20.0)
    assert d[0] == pytest.approx(5.0 * math.sqrt(2))


def test_ray_cast_along_a_wall_hits_its_end():
    # a robot in a doorway of the wall y = 10 looks along the wall line
    walls = np.array([[0.0, 10.0, 6.5, 10.0], [7.9, 10.0, 13.0, 10.0]])
    o = np.array([[7.2, 10.0], [7.2, 10.0], [3.0, 10.0]])
    d = ray_cast(walls, o, np.array([0.0, math.pi, 0.0]), 8.0)
    np.testing.assert_allclose(d, [0.7, 0.7, 0.0], atol=1e-9)


def test_ray_cast_circles_skip_own_disc():
    circles = np.array([[0.0, 0.0, 0.22], [3.0, 0.0, 0.22], [3.0, 2.0, 0.5]])
    o = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [10.0, 0.0]])
    a = np.array([0.0, math.atan2(2.0, 3.0), math.pi / 2, math.pi])
    d = ray_cast(np.zeros((0, 4)), o, a, 8.0, circles)
    np.testing.assert_allclose(d, [3.0 - 0.22, math.hypot(3.0, 2.0) - 0.5, 8.0, 7.0 - 0.22])
    walls = np.array([[2.0, -1.0, 2.0, 1.0]])
    assert ray_cast(walls, o[:1], a[:1], 8.0, circles)[0] == pytest.approx(2.0)


def _reference_cast(walls, origin, angle, max_range, circles, tol):
    """Reference by a different route: each segment taken into the ray's own frame.

    tol > 0 counts near misses as hits (a lower bound on the distance); tol < 0 counts
    only clear crossings (an upper bound). Any sane caster lies between the two.
    """
    c, s = math.cos(angle), math.sin(angle)
    best = max_range
    for x0, y0, x1, y1 in walls:
        # ray frame: origin at the ray's start, x along the ray
        ax, ay = (
            c * (x0 - origin[0]) + s * (y0 - origin[1]),
            -s * (x0 - origin[0]) + c * (y0 - origin[1]),
        )
        bx, by = (
            c * (x1 - origin[0]) + s * (y1 - origin[1]),
            -s * (x1 - origin[0]) + c * (y1 - origin[1]),
        )
        if tol >= 0:
            # part of the segment within tol of the x-axis, then its nearest x >= -tol
            if abs(by - ay) < 1e-15:
                lo_s, hi_s = (0.0, 1.0) if abs(ay) <= tol else (1.0, 0.0)
            else:
                s1, s2 = (-tol - ay) / (by - ay), (tol - ay) / (by - ay)
                lo_s, hi_s = max(0.0, min(s1, s2)), min(1.0, max(s1, s2))
            if lo_s <= hi_s:
                xs = (ax + lo_s * (bx - ax), ax + hi_s * (bx - ax))
                if max(xs) >= -tol:
                    best = min(best, max(0.0, min(xs)))
        else:
            if min(ay, by) < tol and max(ay, by) > -tol:
                x = ax + (bx - ax) * (-ay) / (by - ay)
                if x > -tol:
                    best = min(best, x)
    for cx, cy, r in circles:
        fx, fy = cx - origin[0], cy - origin[1]
        if fx * fx + fy * fy <= r * r:
            continue
        along = c * fx + s * fy
        across2 = fx * fx + fy * fy - along * along
        if across2 <= (r + tol) ** 2 and along > 0:
            best = min(best, along - math.sqrt(max(r * r - across2, 0.0)))
    return best


coord = st.floats(0.0, 20.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    walls=st.lists(st.tuples(coord, coord, coord, coord), min_size=1, max_size=8),
    rays=st.lists(
        st.tuples(
            coord,
            coord,
            st.one_of(
                st.floats(-math.pi, math.pi),
                st.sampled_from([0.0, math.pi / 2, math.pi, -math.pi / 2]),
            ),
        ),
        min_size=1,
        max_size=6,
    ),
    discs=st.lists(st.tuples(coord, coord, st.floats(0.05, 2.0)), max_size=3),
)
def test_ray_cast_matches_reference(walls, rays, discs):
    w = np.array(walls, dtype=np.float64).reshape(-1, 4)
    w = w[np.hypot(w[:, 2] - w[:, 0], w[:, 3] - w[:, 1]) > 1e-3]
    r = np.array(rays, dtype=np.float64).reshape(-1, 3)
    circles = np.array(discs, dtype=np.float64).reshape(-1, 3)
    got = ray_cast(w, r[:, :2], r[:, 2], 50.0, circles)
    for i, (x, y, a) in enumerate(r):
        lo = _reference_cast(w, (x, y), a, 50.0, circles, 1e-7)
        hi = _reference_cast(w, (x, y), a, 50.0, circles, -1e-7)
        assert lo - 1e-6 <= got[i] <= hi + 1e-6, (i, lo, got[i], hi)


# --- the text picture ---------------------------------------------------------------


def test_world_text():
    txt = world_text(load_world("rooms1"))
    lines = txt.splitlines()
    assert lines[0].startswith("rooms1: 30 x 20 m, sectors 6 x 4 (24), 11 walls")
    pic = lines[1:]
    assert len(pic) == 20 and all(len(ln) == 60 for ln in pic)
    assert set("".join(pic)) == {"#", ".", "S"}
    assert pic[0] == "#" * 60 and pic[-1] == "#" * 60
    assert pic[1][1] == "S" and "S" not in "".join(pic[6:])
    # the wall y = 10 (the 10th row from the top) shows its two doorways as gaps
    row = pic[9]
    assert [len(g) for g in row.split("#") if g] == [3, 3]
