"""Map snapshots: exact round trips, changed tiles only, the map rebuilt (swarm/core/snapshot.py)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
import zstandard
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core import snapshot
from swarm.core.geometry import Pose2D
from swarm.core.maps import beam_angles
from swarm.core.tiles import LAYER_DTYPES
from tests.core.sample_maps import CAP, TC, S, busy_map, tiles_equal

pytestmark = pytest.mark.unit


def test_map_round_trip_is_exact_for_all_layers():
    m = busy_map()
    tiles, versions = snapshot.map_tiles(m)
    assert {t[0] for t in tiles} == {"occupancy", "pheromone", "trace"}
    assert len(versions) == len(tiles)
    back = snapshot.decode_tiles(snapshot.encode_tiles(tiles), TC, CAP)
    assert tiles_equal(tiles, back)
    ph = [v for layer, _, _, v in back if layer == "pheromone"]
    assert any(np.isnan(v).any() for v in ph) and any((~np.isnan(v)).any() for v in ph)


def test_empty_block_round_trips():
    assert snapshot.decode_tiles(snapshot.encode_tiles([]), TC, CAP) == []


tile_values = {
    "occupancy": st.floats(-4.0, 4.0, width=32),
    "pheromone": st.one_of(st.just(float("nan")), st.floats(0.0, 1.0, width=32)),
    "trace": st.integers(0, 1),
}


@st.composite
def tile_lists(draw):
    keys = draw(st.lists(st.tuples(st.sampled_from(list(tile_values)), st.integers(-50, 50),
                                   st.integers(-50, 50)), unique=True, max_size=6))
    out = []
    for layer, tx, ty in keys:
        fill = draw(tile_values[layer])
        vals = np.full((4, 4), fill, dtype=LAYER_DTYPES[layer])
        vals[draw(st.integers(0, 3)), draw(st.integers(0, 3))] = draw(tile_values[layer])
        out.append((layer, tx, ty, vals))
    return out


@hsettings(max_examples=60, deadline=None)
@given(tile_lists())
def test_random_tiles_round_trip(tiles):
    back = snapshot.decode_tiles(snapshot.encode_tiles(tiles), 4, CAP)
    assert tiles_equal(tiles, back)


def test_first_snapshot_is_full_then_only_changed_tiles():
    m = busy_map(3)
    tracker = snapshot.SnapshotTracker()
    blob, n, versions = tracker.delta(m)
    tracker.commit(versions)
    full, _ = snapshot.map_tiles(m)
    assert n == len(full) > 0
    assert tiles_equal(snapshot.decode_tiles(blob, TC, CAP), full)
    # nothing changed: an empty delta
    blob, n, versions = tracker.delta(m)
    assert n == 0 and snapshot.decode_tiles(blob, TC, CAP) == []
    tracker.commit(versions)
    # one new trace cell far away: exactly that tile (new) is in the delta
    m.trace.mark(Pose2D(20.0, 20.0, 0.0))
    blob, n, versions = tracker.delta(m)
    got = snapshot.decode_tiles(blob, TC, CAP)
    assert [(layer, tx, ty) for layer, tx, ty, _ in got] == [("trace", 6, 6)]
    tracker.commit(versions)
    # a scan changes occupancy tiles only (evaporation alone never makes a tile new)
    m.occupancy.update_from_scan(Pose2D(0.0, 0.0, 0.0),
                                 np.full(S.laser_beams, 1.0), beam_angles(S))
    m.time += 50
    got = snapshot.decode_tiles(tracker.delta(m)[0], TC, CAP)
    assert got and {layer for layer, *_ in got} == {"occupancy"}
    assert len(got) < len(full)


def test_trace_only_deltas_leave_the_other_layers_to_the_next_full_one():
    m = busy_map(3)
    tracker = snapshot.SnapshotTracker()
    blob, n, versions = tracker.delta(m, full=True)
    tracker.commit(versions)
    m.trace.mark(Pose2D(20.0, 20.0, 0.0))
    m.occupancy.update_from_scan(Pose2D(0.0, 0.0, 0.0), np.full(S.laser_beams, 1.0),
                                 beam_angles(S))
    blob, n, versions = tracker.delta(m, layers=("trace",))
    assert {t[0] for t in snapshot.decode_tiles(blob, TC, CAP)} == {"trace"} and n == 1
    tracker.commit(versions, ("trace",))
    # the occupancy change is still owed to an all-layer delta; the trace one is not
    got = snapshot.decode_tiles(tracker.delta(m)[0], TC, CAP)
    assert got and {t[0] for t in got} == {"occupancy"}
    # a keyframe sends everything whatever the layers asked
    assert tracker.delta(m, full=True, layers=("trace",))[1] == \
        len(snapshot.map_tiles(m)[0])


def test_snapshots_are_compressed_at_the_snapshot_level():
    """The log's snapshots use zstd level 1; the shares on the radio keep level 3."""
    m = busy_map(3)
    blob, n, _ = snapshot.SnapshotTracker().delta(m, full=True)
    tiles, _ = snapshot.map_tiles(m)
    body = [[layer, int(tx), int(ty), np.ascontiguousarray(
        v, dtype=LAYER_DTYPES[layer]).tobytes()] for layer, tx, ty, v in tiles]
    raw = msgpack.packb(body, use_bin_type=True)
    assert snapshot.SNAPSHOT_LEVEL == 1
    assert blob == zstandard.ZstdCompressor(level=1).compress(raw)
    assert blob != zstandard.ZstdCompressor(level=3).compress(raw)
    assert snapshot.encode_tiles(tiles) == blob


def test_tile_map_rebuilds_the_published_map():
    m = busy_map(4)
    tiles, _ = snapshot.map_tiles(m)
    tm = snapshot.TileMap(TC, S.cell_size, S.rho)
    tm.apply(snapshot.decode_tiles(snapshot.encode_tiles(tiles), TC, CAP), True, m.time)
    for layer in ("occupancy", "trace"):
        arr, corner = tm.dense(layer)
        want, want_corner = m.layer(layer).dense()
        assert corner == want_corner
        np.testing.assert_array_equal(arr, want)


def _tiles_of(rng: np.random.Generator, layer: str, keys: list[tuple[int, int]]) -> np.ndarray:
    n = len(keys)
    if layer == "occupancy":
        vals = rng.normal(0, 3, (n, TC, TC)).astype(np.float32)
        vals[rng.random((n, TC, TC)) < 0.5] = 0.0
    elif layer == "pheromone":
        vals = rng.random((n, TC, TC), dtype=np.float32)
        vals[rng.random((n, TC, TC)) < 0.3] = np.nan
    else:
        vals = (rng.random((n, TC, TC)) < 0.2).astype(np.uint8)
    return vals


@given(st.integers(0, 2**32 - 1), st.lists(st.tuples(
    st.booleans(), st.integers(1, 30),
    st.lists(st.tuples(st.sampled_from(["occupancy", "pheromone", "trace"]),
                       st.integers(-6, 6), st.integers(-6, 6)), max_size=12, unique=True)),
    min_size=1, max_size=8))
@hsettings(max_examples=80, deadline=None)
def test_tile_canvas_is_tile_map_dense(seed, snapshots):
    """A canvas per layer, fed the snapshots' tiles layer by layer, gives what TileMap.dense
    gives for the same snapshots, cell for cell (NaN where it has NaN)."""
    rng = np.random.default_rng(seed)
    rho = 0.01
    tm = snapshot.TileMap(TC, S.cell_size, rho)
    fills = {"occupancy": 0.0, "pheromone": np.nan, "trace": 0}
    canvases = {layer: snapshot.TileCanvas(TC, S.cell_size, LAYER_DTYPES[layer], fills[layer],
                                           keep=1.0 - rho if layer == "pheromone" else 1.0)
                for layer in fills}
    map_time = 0
    for keyframe, step, keys in snapshots:
        map_time += step
        tiles = []
        for layer in fills:
            ks = [(x, y) for lay, x, y in keys if lay == layer]
            tiles += [snapshot.Tile(layer, tx, ty, v)
                      for (tx, ty), v in zip(ks, _tiles_of(rng, layer, ks), strict=True)]
        blob = snapshot.encode_tiles(tiles)
        tm.apply(snapshot.decode_tiles(blob, TC, CAP), keyframe, map_time)
        if keyframe:
            for c in canvases.values():
                c.clear()
        for layer, (txs, tys, vals) in snapshot.decode_tile_blocks(blob, TC, CAP).items():
            canvases[layer].put(txs, tys, vals, map_time)
        for layer, canvas in canvases.items():
            want, want_corner = tm.dense(layer)
            got, corner = canvas.dense(map_time)
            assert corner == want_corner and got.dtype == want.dtype
            assert got.tobytes() == want.tobytes(), layer


def test_tile_blocks_are_the_tiles_by_layer():
    tiles, _ = snapshot.map_tiles(busy_map(2))
    blob = snapshot.encode_tiles(tiles)
    blocks = snapshot.decode_tile_blocks(blob, TC, CAP)
    flat = [(layer, int(tx), int(ty), vals[i]) for layer, (txs, tys, vals) in blocks.items()
            for i, (tx, ty) in enumerate(zip(txs, tys, strict=True))]
    assert tiles_equal(sorted(flat, key=lambda t: t[:3]),
                       sorted(snapshot.decode_tiles(blob, TC, CAP), key=lambda t: t[:3]))
    assert snapshot.decode_tile_blocks(snapshot.encode_tiles([]), TC, CAP) == {}
