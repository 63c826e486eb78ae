"""`comparable`: what two same-seed runs must agree on."""

from __future__ import annotations

import pytest

from swarm.runlog.summary import comparable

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


def test_explored_curve_kept_tile_by_tile_equals_the_whole_layer():
    """The summary's exploration curve keeps each trace tile's sectors from snapshot to
    snapshot; after every snapshot (tiles changed, the layer's box growing down and left,
    a keyframe) it gives exactly what the whole layer gives."""
    import numpy as np

    from swarm.core import metrics
    from swarm.core.geometry import Pose2D
    from swarm.core.snapshot import TileMap
    from swarm.core.world import load_world
    from swarm.runlog.summary import TraceSectors

    world = load_world("rooms1")
    tc, c = 32, 0.1
    rng = np.random.default_rng(7)
    start = Pose2D(4.2, 3.1, 0.7)
    tm, cache = TileMap(tc, c), TraceSectors()
    seen = set()
    for step in range(40):
        keyframe = step == 25
        n = 12 if keyframe else int(rng.integers(1, 4))
        # tiles around the start, sometimes further down and left (the box's corner moves)
        reach = 2 + step // 8
        keys = {(int(rng.integers(-reach, 4)), int(rng.integers(-reach, 4))) for _ in range(n)}
        tiles = []
        for tx, ty in sorted(keys):
            vals = (rng.random((tc, tc)) < 0.02).astype(np.uint8)
            tiles.append(("trace", tx, ty, vals))
        tm.apply(tiles, keyframe, step)
        got = cache.explored(tm, {(tx, ty) for _, tx, ty, _ in tiles}, keyframe, start, world)
        trace, corner = tm.dense("trace")
        want = metrics.explored_fraction(trace, corner, c, start, world)
        assert got == want, step
        seen.add(got)
    assert len(seen) > 5  # the curve moved
