"""The one tile-list decoder: refusals, bombs and random input (swarm/core/tiles.py)."""

from __future__ import annotations

import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core import snapshot
from swarm.core import tiles as tiles_module
from swarm.core.errors import MessageError
from swarm.core.tiles import LAYER_DTYPES, compress
from tests.core.sample_maps import CAP, TC, busy_map, good_tile, pack, refused


@pytest.mark.unit
def test_truncated_blobs_are_refused():
    blob = snapshot.encode_tiles(snapshot.map_tiles(busy_map(2))[0])
    for cut in (0, 1, 4, 12, len(blob) // 2, len(blob) - 1):
        refused(blob[:cut])


@pytest.mark.unit
def test_oversized_output_is_refused():
    blob = snapshot.encode_tiles(snapshot.map_tiles(busy_map(2))[0])
    refused(blob, "oversized", cap=1000)


@pytest.mark.unit
def test_decompression_bomb_is_refused_and_small():
    """200 MB of zeros in a few kB; a 16 MB cap must stop it without inflating it all (the
    peak memory says so: a decoder that inflated the whole bomb would hold 200 MB)."""
    cobj = zstandard.ZstdCompressor(level=3).compressobj()
    chunk = bytes(1 << 20)
    bomb = b"".join(cobj.compress(chunk) for _ in range(200)) + cobj.flush()
    assert len(bomb) < 100_000
    tracemalloc.start()
    try:
        refused(bomb, "oversized", cap=CAP)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024 * 1024


@pytest.mark.unit
@pytest.mark.parametrize("blob", ["text", 12, None, ["a"]])
def test_wrong_type_block_is_refused(blob):
    refused(blob)


@pytest.mark.unit
def test_not_zstd_is_refused():
    refused(b"\x00" * 40, "zstd")


@pytest.mark.unit
@pytest.mark.parametrize("body, reason", [
    ({"a": 1}, "shape"),  # not a list
    ([["trace", 0, 0]], "shape"),  # three fields
    ([good_tile()[:3] + [b"", 1]], "shape"),  # five fields
    ([["walls", 0, 0, b""]], "value"),  # unknown layer
    ([["trace", True, 0, good_tile()[3]]], "value"),  # bool index
    ([["trace", 0, 1.5, good_tile()[3]]], "value"),  # float index
    ([["trace", 2_000_000, 0, good_tile()[3]]], "value"),  # absurd index
    ([["trace", 0, 0, "cells"]], "type"),  # cells not bytes
    ([["trace", 0, 0, bytes(TC * TC - 1)]], "shape"),  # one cell short
    ([["occupancy", 0, 0, bytes(TC * TC)]], "shape"),  # uint8 size for float32
    ([good_tile(), good_tile()], "value"),  # duplicate tile
    ([["occupancy", 0, 0, np.full((TC, TC), np.inf, "<f4").tobytes()]], "value"),
    ([["pheromone", 0, 0, np.full((TC, TC), 1.5, "<f4").tobytes()]], "value"),
    ([["trace", 0, 0, np.full((TC, TC), 2, "u1").tobytes()]], "value"),
])
def test_malformed_tiles_are_refused(body, reason):
    refused(pack(body), reason)


@pytest.mark.unit
def test_too_many_tiles_are_refused(monkeypatch):
    body = [good_tile(tx=i) for i in range(5)]
    monkeypatch.setattr(tiles_module, "MAX_TILES", 4)
    with pytest.raises(MessageError) as exc:
        snapshot.decode_tiles(pack(body), TC, CAP)
    assert exc.value.reason == "oversized"


@pytest.mark.unit
def test_not_msgpack_inside_is_refused():
    refused(compress(b"\xc1\xc1\xc1"), "msgpack")


@pytest.mark.unit
@pytest.mark.parametrize("layer", [[1], {"a": 1}])
def test_unhashable_layer_is_refused(layer):
    refused(pack([[layer, 0, 0, b""]]), "value")


@pytest.mark.unit
@hsettings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=512))
def test_random_bytes_only_raise_message_error(blob):
    try:
        snapshot.decode_tiles(blob, TC, CAP)
    except MessageError:
        pass


hashable = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1),
                     st.floats(), st.text(max_size=12), st.binary(max_size=64),
                     st.sampled_from(list(LAYER_DTYPES)))


# unhashable values are left out here: see test_unhashable_layer_is_refused
items = st.one_of(st.lists(hashable, min_size=4, max_size=4), hashable,
                  st.lists(hashable, max_size=6))


@pytest.mark.unit
@hsettings(max_examples=150, deadline=None)
@given(st.lists(items, max_size=5))
def test_random_msgpack_bodies_only_raise_message_error(body):
    try:
        out = snapshot.decode_tiles(pack(body), 4, CAP)
    except MessageError:
        return
    for layer, _tx, _ty, vals in out:
        assert layer in LAYER_DTYPES and vals.shape == (4, 4)


@pytest.mark.proc
def test_compression_is_safe_from_several_threads():
    """`swarm experiment --jobs 2` reads two trials' logs at once; one shared zstd context
    crashed the process (SIGSEGV). Run in a child so that a crash fails this test only."""
    code = """
import threading, numpy as np
from swarm.core.tiles import compress, decompress_capped
rng = np.random.default_rng(0)
blobs = [rng.integers(0, 4, 300_000, dtype=np.uint8).tobytes() for _ in range(4)]
bad = []
def work(b):
    for _ in range(60):
        if decompress_capped(compress(b), 1 << 20) != b:
            bad.append(1)
ts = [threading.Thread(target=work, args=(b,)) for b in blobs]
[t.start() for t in ts]
[t.join() for t in ts]
print("bad", len(bad))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-1000:]}"
    assert proc.stdout.strip() == "bad 0"


@pytest.mark.unit
def test_a_bad_tile_among_good_ones_is_named_by_its_place():
    """Values are checked a layer at a time; the error still names the tile's index."""
    ph_ok = np.full((TC, TC), 0.5, "<f4").tobytes()
    ph_bad = np.full((TC, TC), 0.5, "<f4")
    ph_bad[3, 4] = -0.1
    body = [good_tile(tx=0), ["pheromone", 0, 0, ph_ok], good_tile(tx=1),
            ["pheromone", 1, 0, ph_bad.tobytes()], ["pheromone", 2, 0, ph_ok]]
    err = refused(pack(body), "value")
    assert "tile 3" in str(err) and "pheromone" in str(err)
    tiles = snapshot.decode_tiles(pack(body[:3] + body[4:]), TC, CAP)
    assert [(t[0], t[1]) for t in tiles] == [("trace", 0), ("pheromone", 0), ("trace", 1),
                                             ("pheromone", 2)]
    assert tiles[1][3].shape == (TC, TC) and float(tiles[1][3][0, 0]) == 0.5


@pytest.mark.unit
def test_compress_each_gives_each_rows_own_frame():
    """One call for many tiles: the frames `compress` makes of each, and back again."""
    rng = np.random.default_rng(3)
    rows = rng.integers(0, 4, size=(5, 64), dtype=np.uint8)
    rows[2] = 0
    frames = tiles_module.compress_each(rows, -1)
    assert frames == [compress(r.tobytes(), -1) for r in rows]
    assert tiles_module.decompress_own_each(frames) == rows.tobytes()
    assert tiles_module.compress_each(rows[:0], -1) == []
    assert tiles_module.decompress_own_each([]) == b""


@pytest.mark.unit
def test_broadcast_fast_path_takes_what_the_checks_take_and_nothing_malformed():
    """`kernels.broadcast_items` gives a well-formed broadcast's items for one robot as the
    checks in Python do, and None (the checks then name the fault) for anything else."""
    from swarm.core import kernels

    sizes = {"occupancy": TC * TC, "trace": TC * TC}
    cells = bytes(TC * TC)
    groups = [[1, 2], [2], [3]]
    items = [[0, "occupancy", 0, 0, 0, cells], [1, "occupancy", 1, 0, 1, cells],
             [2, "occupancy", 0, 0, 0, cells], [1, "trace", -3, 4, 0, cells]]

    def fast(g, it, robot=2):
        return kernels.broadcast_items(g, it, robot, sizes, (0, 1), tiles_module.MAX_TILES,
                                       tiles_module.MAX_INDEX)

    want = tiles_module._checked_items([it[1:] for it in items if 2 in groups[it[0]]], sizes,
                                       (0, 1))
    assert fast(groups, items) == want and len(want) == 3
    assert fast(groups, items, robot=9) == []
    bad_items = [
        [[0, "occupancy", 0, 0, 0, cells], [1, "occupancy", 0, 0, 1, cells]],  # a repeat
        [[0, "nope", 0, 0, 0, cells]],
        [[0, "occupancy", 0, 0, 2, cells]],  # kind
        [[0, "occupancy", True, 0, 0, cells]],
        [[0, "occupancy", 0, tiles_module.MAX_INDEX + 1, 0, cells]],
        [[0, "occupancy", 0, 0, 0, cells[1:]]],
        [[0, "occupancy", 0, 0, 0, "text"]],
        [[0, "occupancy", 0, 0, 0]],
        [[3, "occupancy", 0, 0, 0, cells]],  # no such recipients
        [(0, "occupancy", 0, 0, 0, cells)],
    ]
    for bad in bad_items:
        assert fast(groups, bad) is None, bad
    assert fast([[1, "2"]], items[:1]) is None
    assert fast([(2,)], items[:1]) is None
    # an item for someone else is not looked at past its recipients
    assert fast(groups, [[2, "nope"]]) == []
