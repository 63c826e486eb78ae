"""Tiles on the wire: the tile-list decoder's refusals and bombs, snapshots, and shares."""

from __future__ import annotations

import time
import tracemalloc

import msgpack
import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from swarm.core import share, snapshot
from swarm.core import tiles as tiles_module
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.maps import RobotMap, beam_angles
from swarm.core.messages import Share
from swarm.core.settings import Settings
from swarm.core.tiles import LAYER_DTYPES, compress

pytestmark = pytest.mark.unit

S = Settings()
TC = S.tile_cells
CAP = 16 * 1024 * 1024


def busy_map(steps: int = 6) -> RobotMap:
    """A map with all three layers written, from a few scans along a line."""
    m = RobotMap(S)
    angles = beam_angles(S)
    ranges = np.where(np.arange(angles.size) % 7 == 0, 2.5, S.laser_range)
    for t in range(steps):
        pose = Pose2D(0.4 * t, 0.1 * t, 0.2 * t)
        m.occupancy.update_from_scan(pose, ranges, angles)
        m.trace.mark(pose)
        m.pheromone.deposit(t, pose, ranges, angles)
        m.time = t
    return m


def pack(body) -> bytes:
    return compress(msgpack.packb(body, use_bin_type=True))


def refused(blob, reason: str | None = None, cap: int = CAP) -> MessageError:
    with pytest.raises(MessageError) as exc:
        snapshot.decode_tiles(blob, TC, cap)
    if reason is not None:
        assert exc.value.reason == reason, exc.value
    return exc.value


def as_share(enc: share.Encoded, map_time: int) -> Share:
    """The wire message that carries an encoded share."""
    return Share(t=max(map_time, 0), sender=1, to=0, pose=(0.0, 0.0, 0.0), bearing=0.0,
                 map_time=map_time, tiles=enc.blob, tile_count=enc.tiles,
                 full_bytes=enc.full_bytes, seq=enc.seq, base=enc.base, want_full=False)


def tiles_equal(a, b) -> bool:
    if len(a) != len(b):
        return False
    for (la, xa, ya, va), (lb, xb, yb, vb) in zip(a, b, strict=True):
        if (la, xa, ya) != (lb, xb, yb) or va.dtype != vb.dtype:
            return False
        if not np.array_equal(va, vb, equal_nan=True):
            return False
    return True


# -- round trip -----------------------------------------------------------------------------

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


# -- refusals -------------------------------------------------------------------------------

def good_tile(layer="trace", tx=0, ty=0):
    dt = LAYER_DTYPES[layer]
    return [layer, tx, ty, np.zeros((TC, TC), dtype=dt).tobytes()]


def test_truncated_blobs_are_refused():
    blob = snapshot.encode_tiles(snapshot.map_tiles(busy_map(2))[0])
    for cut in (0, 1, 4, 12, len(blob) // 2, len(blob) - 1):
        refused(blob[:cut])


def test_oversized_output_is_refused():
    blob = snapshot.encode_tiles(snapshot.map_tiles(busy_map(2))[0])
    refused(blob, "oversized", cap=1000)


def test_decompression_bomb_is_refused_quickly_and_small():
    """200 MB of zeros in a few kB; a 16 MB cap must stop it without inflating it all."""
    cobj = zstandard.ZstdCompressor(level=3).compressobj()
    chunk = bytes(1 << 20)
    bomb = b"".join(cobj.compress(chunk) for _ in range(200)) + cobj.flush()
    assert len(bomb) < 100_000
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        refused(bomb, "oversized", cap=CAP)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024 * 1024
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.parametrize("blob", ["text", 12, None, ["a"]])
def test_wrong_type_block_is_refused(blob):
    refused(blob)


def test_not_zstd_is_refused():
    refused(b"\x00" * 40, "zstd")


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


def test_too_many_tiles_are_refused(monkeypatch):
    body = [good_tile(tx=i) for i in range(5)]
    monkeypatch.setattr(tiles_module, "MAX_TILES", 4)
    with pytest.raises(MessageError) as exc:
        snapshot.decode_tiles(pack(body), TC, CAP)
    assert exc.value.reason == "oversized"


def test_not_msgpack_inside_is_refused():
    refused(compress(b"\xc1\xc1\xc1"), "msgpack")


@pytest.mark.parametrize("layer", [[1], {"a": 1}])
def test_unhashable_layer_is_refused(layer):
    refused(pack([[layer, 0, 0, b""]]), "value")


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


@hsettings(max_examples=150, deadline=None)
@given(st.lists(items, max_size=5))
def test_random_msgpack_bodies_only_raise_message_error(body):
    try:
        out = snapshot.decode_tiles(pack(body), 4, CAP)
    except MessageError:
        return
    for layer, _tx, _ty, vals in out:
        assert layer in LAYER_DTYPES and vals.shape == (4, 4)


# -- deltas ---------------------------------------------------------------------------------

def test_first_share_is_full_then_only_changed_tiles():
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


# -- the shares' coding (swarm/core/share.py) ------------------------------------------------------

def test_share_deltas_full_first_then_changes_only():
    m = busy_map(3)
    out, into = share.PeerLink(), share.PeerLink()
    first = share.encode_share(m, out, S)
    assert first.base == -1 and first.tiles == len(snapshot.map_tiles(m)[0])
    dec = share.decode_share(as_share(first, m.time), into, S)
    assert into.ref_in_seq == -1, "decoding alone leaves the link as it was"
    dec.commit(into)
    got = dec.tiles
    want = {(layer, tx, ty): v for layer, tx, ty, v in snapshot.map_tiles(m)[0]}
    assert {(layer, tx, ty) for layer, tx, ty, _ in got} == set(want)
    for layer, tx, ty, v in got:  # quantised: equal up to one step
        ref = want[(layer, tx, ty)].astype(np.float64)
        step = {"occupancy": S.l_max / 127, "pheromone": 1 / 254, "trace": 0}[layer]
        np.testing.assert_array_equal(np.isnan(v), np.isnan(ref))
        np.testing.assert_allclose(np.nan_to_num(v), np.nan_to_num(ref), atol=step / 2 + 1e-6)
    # nothing changed: an empty delta, coded against the first
    second = share.encode_share(m, out, S)
    assert second.tiles == 0 and second.base == first.seq
    dec = share.decode_share(as_share(second, m.time), into, S)
    assert dec.tiles == []
    dec.commit(into)
    # one new tile: only it
    m.trace.mark(Pose2D(20.0, 20.0, 0.0))
    third = share.encode_share(m, out, S)
    got = share.decode_share(as_share(third, m.time), into, S).tiles
    assert [(layer, tx, ty) for layer, tx, ty, _ in got] == [("trace", 6, 6)]


@pytest.mark.parametrize("robots", [3, share.PACK_FROM_ROBOTS, 20])
def test_kept_copies_are_packed_in_large_swarms_and_equal_on_both_sides(robots):
    s = S.replace(robots=robots)
    packs = robots >= share.PACK_FROM_ROBOTS
    assert share.packs(s) == packs
    m = busy_map(3)
    out, into = share.PeerLink(), share.PeerLink()
    first = share.encode_share(m, out, s)
    share.decode_share(as_share(first, m.time), into, s).commit(into)
    assert out.ref_out.keys() == into.ref_in.keys() and out.ref_out
    tc = s.tile_cells
    raw = packed = 0
    for key, (blob, t) in out.ref_out.items():
        assert isinstance(blob, bytes) and into.ref_in[key][1] == t == m.time
        mine = share._unpack(blob, key[0], tc, packs)
        assert mine.shape == (tc, tc) and mine.dtype == share.QDTYPES[key[0]]
        np.testing.assert_array_equal(mine, share._unpack(into.ref_in[key][0], key[0], tc,
                                                          packs))
        raw += mine.nbytes
        packed += len(blob)
    if packs:
        assert packed < raw / 2, "the copies a robot keeps per peer are stored compressed"
    else:
        assert packed == raw, "a small swarm keeps them as they are"


def test_packed_and_raw_copies_code_the_same_shares():
    """Keeping the copies packed or raw is storage only: the same bytes on the wire."""
    m = busy_map(3)
    links = {False: (share.PeerLink(), share.PeerLink()),
             True: (share.PeerLink(), share.PeerLink())}
    sizes = {False: S.replace(robots=3), True: S.replace(robots=20)}
    for step in range(4):
        blobs = {}
        for packs, (out, into) in links.items():
            enc = share.encode_share(m, out, sizes[packs])
            dec = share.decode_share(as_share(enc, m.time), into, sizes[packs])
            dec.commit(into)
            blobs[packs] = (enc.blob, [(k, v.tobytes()) for k, v in dec.quantised.items()],
                            [(t[:3], t[3].tobytes()) for t in
                             share.take_unmerged(into, m.time, sizes[packs])])
        assert blobs[False] == blobs[True], f"share {step}"
        pose = Pose2D(1.0 + step, 0.5 * step, 0.3 * step)
        m.occupancy.update_from_scan(pose, np.full(S.laser_beams, 3.0), beam_angles(S))
        m.pheromone.deposit(m.time + 1, pose, np.full(S.laser_beams, 3.0), beam_angles(S))
        m.time += 20


def test_unmerged_tiles_read_the_same_from_the_fresh_tiles_as_from_the_kept_copy():
    """A share merged in the tick it came takes its tiles unpacked from the decode; one whose
    merge the schedule deferred, and the tiles left from it, are read back from the packed
    copy, aged to the merge's map time. Both give the same floats, bit for bit."""
    m = busy_map(3)
    out, fast, slow = share.PeerLink(), share.PeerLink(), share.PeerLink()

    def receive() -> None:
        enc = share.encode_share(m, out, S)
        for link in (fast, slow):
            share.decode_share(as_share(enc, m.time), link, S).commit(link)
        assert fast.fresh and set(fast.fresh) <= fast.unmerged
        slow.fresh = {}  # as if the share had been decoded in an earlier tick

    def same(map_time: int) -> None:
        got = share.take_unmerged(fast, map_time, S)
        want = share.take_unmerged(slow, map_time, S)
        assert got and [g[:3] for g in got] == [w[:3] for w in want]
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g[3], w[3])
        assert fast.fresh == {} and not fast.unmerged

    receive()
    same(m.time)
    # deferred: two shares before a merge, the first one's tiles aged to the second's time
    for t in (3, 4):
        m.pheromone.deposit(t, Pose2D(2.0, 1.0, 0.4), np.full(S.laser_beams, 3.0),
                            beam_angles(S))
        m.time = t
    receive()
    first = set(fast.unmerged)
    m.trace.mark(Pose2D(20.0, 20.0, 0.0))
    m.time = 60
    receive()
    assert first - set(fast.fresh), "some tiles come from the packed copy only"
    same(60)


def test_aging_a_copy_by_table_gives_the_bits_of_cell_by_cell_arithmetic():
    """Kept pheromone copies are aged through a 256-entry table per lag; every value, at
    lags from one tick to past the evaporation's reach, reads as the dequantise, evaporate,
    quantise of the cell itself would give, and unknown cells stay unknown."""
    rng = np.random.default_rng(3)
    qs = rng.integers(0, 256, size=(6, TC, TC), dtype=np.uint8)
    qs[0, :4] = 0  # unknown cells
    now = 70_000
    since = [now, now - 1, now - 51, now - 400, now - 5_000, 1]
    got = share.aged_stack("pheromone", qs, since, now, S)
    for tile, t in zip(range(len(since)), since, strict=True):
        vals = share.dequantise("pheromone", qs[tile], S.l_max).astype(np.float64)
        want = share.quantise("pheromone", vals * (1.0 - S.rho) ** (now - t), S.l_max)
        np.testing.assert_array_equal(got[tile], want)
    assert (got[0, :4] == 0).all()
    np.testing.assert_array_equal(got[0], qs[0])  # a copy made now does not age
    assert not np.array_equal(got[3], qs[3])  # 400 ticks move values by steps
    assert share.aged_stack("occupancy", qs, since, now, S) is qs


def test_share_against_an_unknown_base_is_refused():
    m = busy_map(2)
    out, into = share.PeerLink(), share.PeerLink()
    share.encode_share(m, out, S)  # lost on the way
    second = share.encode_share(m, out, S)
    with pytest.raises(MessageError) as exc:
        share.decode_share(as_share(second, m.time), into, S)
    assert exc.value.reason == "delta-base" and into.ref_in_seq == -1


def test_share_with_an_unhashable_layer_is_refused():
    blob = pack([[[1], 0, 0, 0, b""]])
    with pytest.raises(MessageError):
        share.decode_share(as_share(share.Encoded(blob, 1, -1, 0, 0), 0), share.PeerLink(), S)


def test_compression_is_safe_from_several_threads():
    """`swarm experiment --jobs 2` reads two trials' logs at once; one shared zstd context
    crashed the process (SIGSEGV). Run in a child so that a crash fails this test only."""
    import subprocess
    import sys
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
