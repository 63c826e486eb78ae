"""Shares between two robots: full first, then coded differences (swarm/core/share.py)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from swarm.core import receive, share, snapshot
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.maps import beam_angles
from swarm.core.messages import Share
from swarm.core.tiles import decompress_own
from tests.core.sample_maps import TC, busy_map, pack
from tests.core.sample_maps import S as DEFAULTS

pytestmark = pytest.mark.unit

S = DEFAULTS.replace(exchange="paper")  # one share per peer (the radio's: test_broadcast)


def as_share(enc: share.Encoded, map_time: int) -> Share:
    """The wire message that carries an encoded share."""
    return Share(t=max(map_time, 0), sender=1, to=0, pose=(0.0, 0.0, 0.0), bearing=0.0,
                 map_time=map_time, tiles=enc.blob, tile_count=enc.tiles,
                 full_bytes=enc.full_bytes, seq=enc.seq, base=enc.base, want_full=False)


def test_share_deltas_full_first_then_changes_only():
    """Cell by cell (`pheromone_share_step = 1`): each cell comes back within one quantum."""
    s = S.replace(pheromone_share_step=1)
    m = busy_map(3)
    out, into = share.PeerLink(), share.PeerLink()
    first = share.encode_share(m, out, s)
    assert first.base == -1 and first.tiles == len(snapshot.map_tiles(m)[0])
    dec = receive.decode_share(as_share(first, m.time), into, s)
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
    second = share.encode_share(m, out, s)
    assert second.tiles == 0 and second.base == first.seq
    dec = receive.decode_share(as_share(second, m.time), into, s)
    assert dec.tiles == []
    dec.commit(into)
    # one new tile: only it
    m.trace.mark(Pose2D(20.0, 20.0, 0.0))
    third = share.encode_share(m, out, s)
    got = receive.decode_share(as_share(third, m.time), into, s).tiles
    assert [(layer, tx, ty) for layer, tx, ty, _ in got] == [("trace", 6, 6)]


@pytest.mark.parametrize("robots", [3, share.PACK_FROM_ROBOTS, 20])
def test_kept_copies_are_packed_in_large_swarms_and_equal_on_both_sides(robots):
    s = S.replace(robots=robots)
    packs = robots >= share.PACK_FROM_ROBOTS
    assert share.packs(s) == packs
    m = busy_map(3)
    out, into = share.PeerLink(), share.PeerLink()
    first = share.encode_share(m, out, s)
    receive.decode_share(as_share(first, m.time), into, s).commit(into)
    assert out.ref_out.keys() == into.ref_in.keys() and out.ref_out
    tc = s.tile_cells
    raw = packed = 0
    for key, (blob, t) in out.ref_out.items():
        assert isinstance(blob, bytes) and into.ref_in[key][1] == t == m.time
        step = share.layer_step(key[0], s)
        mine = share._unpack(blob, key[0], tc, packs, step)
        assert mine.shape == (tc, tc) and mine.dtype == share.QDTYPES[key[0]]
        np.testing.assert_array_equal(mine, share._unpack(into.ref_in[key][0], key[0], tc,
                                                          packs, step))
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
            dec = receive.decode_share(as_share(enc, m.time), into, sizes[packs])
            dec.commit(into)
            blobs[packs] = (enc.blob, [(k, v.tobytes()) for k, v in dec.quantised.items()],
                            [(layer, keys, qs.tobytes()) for layer, (keys, qs) in
                             receive.take_unmerged(into, m.time, sizes[packs]).items()])
        assert blobs[False] == blobs[True], f"share {step}"
        pose = Pose2D(1.0 + step, 0.5 * step, 0.3 * step)
        m.occupancy.update_from_scan(pose, np.full(S.laser_beams, 3.0), beam_angles(S))
        m.pheromone.deposit(m.time + 1, pose, np.full(S.laser_beams, 3.0), beam_angles(S))
        m.time += 20


def test_unmerged_tiles_read_the_same_from_the_fresh_tiles_as_from_the_kept_copy():
    """A share merged in the tick it came takes its tiles unpacked from the decode; one whose
    merge the schedule deferred, and the tiles left from it, are read back from the packed
    copy, aged to the merge's map time. Both give the same codes, bit for bit."""
    m = busy_map(3)
    out, fast, slow = share.PeerLink(), share.PeerLink(), share.PeerLink()

    def arrive() -> None:
        enc = share.encode_share(m, out, S)
        for link in (fast, slow):
            receive.decode_share(as_share(enc, m.time), link, S).commit(link)
        assert fast.fresh and set(fast.fresh) <= fast.unmerged
        # the decode's own stacks, a layer each, holding the fresh tiles
        assert fast.fresh_stacks and all(
            np.array_equal(stack[n], fast.fresh[key][0])
            for keys, stack in fast.fresh_stacks.values() for n, key in enumerate(keys))
        slow.fresh = {}  # as if the share had been decoded in an earlier tick

    def same(map_time: int) -> None:
        got = receive.take_unmerged(fast, map_time, S)
        want = receive.take_unmerged(slow, map_time, S)
        assert got and list(got) == list(want)
        for layer, (keys, qs) in got.items():
            assert keys == want[layer][0]
            np.testing.assert_array_equal(qs, want[layer][1])
        assert fast.fresh == {} and fast.fresh_stacks == {} and not fast.unmerged

    arrive()
    same(m.time)
    # deferred: two shares before a merge, the first one's tiles aged to the second's time
    for t in (3, 4):
        m.pheromone.deposit(t, Pose2D(2.0, 1.0, 0.4), np.full(S.laser_beams, 3.0),
                            beam_angles(S))
        m.time = t
    arrive()
    first = set(fast.unmerged)
    m.trace.mark(Pose2D(20.0, 20.0, 0.0))
    m.time = 60
    arrive()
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
        receive.decode_share(as_share(second, m.time), into, S)
    assert exc.value.reason == "delta-base" and into.ref_in_seq == -1


def test_share_with_an_unhashable_layer_is_refused():
    blob = pack([[[1], 0, 0, 0, b""]])
    with pytest.raises(MessageError):
        receive.decode_share(as_share(share.Encoded(blob, 1, -1, 0, 0), 0), share.PeerLink(), S)


def test_coarse_pheromone_blocks_round_trip_and_both_sides_keep_the_same_copy():
    """With pheromone_share_step = 4 a share carries one pheromone value per 4 x 4 block (the
    mean of its known cells) and a bit per cell for which cells are known; the receiver
    sets the known cells to it, and its copy is the sender's bit for bit, through deltas
    and evaporation."""
    s = S.replace(pheromone_share_step=4)
    vals = np.full((1, TC, TC), np.nan, dtype=np.float32)
    vals[0, :4, :4] = [[0.2, 0.4, np.nan, 0.6]] * 4  # known cells' mean: 0.4
    vals[0, 4:8, :4] = 0.9
    got = share.coarse(vals, 4)
    assert got.shape == vals.shape
    np.testing.assert_array_equal(np.isnan(got), np.isnan(vals))  # no cell becomes known
    np.testing.assert_allclose(got[0, :4, [0, 1, 3]], 0.4, rtol=1e-6)
    np.testing.assert_array_equal(got[0, 4:8, :4], np.float32(0.9))
    np.testing.assert_array_equal(share.coarse(got, 4), got)  # blocks are kept as they are
    m = busy_map(3)
    out, into = share.PeerLink(), share.PeerLink()
    angles = beam_angles(S)
    for step in range(3):
        enc = share.encode_share(m, out, s)
        body = msgpack.unpackb(decompress_own(enc.blob))
        assert {len(item[4]) for item in body if item[0] == "pheromone"} <= \
            {(TC // 4) ** 2 + TC * TC // 8}
        assert any(item[0] == "pheromone" for item in body)
        receive.decode_share(as_share(enc, m.time), into, s).commit(into)
        assert out.ref_out.keys() == into.ref_in.keys()
        for key, (blob, t) in out.ref_out.items():
            assert (blob, t) == into.ref_in[key], f"share {step}, tile {key}"
            if key[0] == "pheromone":  # a block's known cells hold one code
                q = share._unpack(blob, key[0], TC, False)
                full = np.repeat(np.repeat(share.block_codes(q, 4), 4, 0), 4, 1)
                np.testing.assert_array_equal(q, np.where(q != 0, full, 0))
        pose = Pose2D(1.0 + step, 0.5 * step, 0.3 * step)
        m.pheromone.deposit(m.time + 1, pose, np.full(S.laser_beams, 3.0), angles)
        m.time += 20


def test_coarse_pheromone_merged_on_and_on_stays_where_it_was_laid():
    """Robot A's map merged into B, B's into C (same frame): with 4 x 4 blocks each keeps
    exactly A's known pheromone cells, where a block spread over all its cells would grow
    them at every hop."""
    from swarm.core.integration import merge_codes
    from swarm.core.maps import RobotMap

    s = S.replace(pheromone_share_step=4, robots=3)
    src = busy_map(3)
    known = [int(np.isfinite(src.pheromone.grid.data).sum())]
    for _ in range(2):
        link, into = share.PeerLink(), share.PeerLink()
        receive.decode_share(as_share(share.encode_share(src, link, s), src.time), into,
                           s).commit(into)
        dst = RobotMap(s)
        dst.time = src.time
        merge_codes(dst, receive.take_unmerged(into, src.time, s), Pose2D(0.0, 0.0, 0.0))
        known.append(int(np.isfinite(dst.pheromone.grid.data).sum()))
        src = dst
    assert known[0] > 1000 and known == [known[0]] * 3, known


@pytest.mark.parametrize("packs", [False, True])
def test_kept_tiles_pack_and_unpack_as_a_stack(packs):
    """A stack of tiles packed in one call reads back as `_pack` and `_unpack` tile by tile."""
    rng = np.random.default_rng(5)
    q = rng.integers(0, 3, size=(4, TC, TC), dtype=np.uint8)
    blobs = share._pack_stack(q, packs)
    assert blobs == [share._pack(t.tobytes(), packs) for t in q]
    back = share._unpack_stack(blobs, "occupancy", TC, packs)
    np.testing.assert_array_equal(back, q)
    for blob, t in zip(blobs, q, strict=True):
        np.testing.assert_array_equal(share._unpack(blob, "occupancy", TC, packs), t)


def test_a_tile_the_peer_holds_unchanged_keeps_its_kept_bytes():
    """A tile whose version moved but whose quantised cells did not goes to no one and
    keeps its kept bytes (the same object: not packed again); a pheromone tile is aged,
    so it is packed anew."""
    s = S.replace(robots=20)
    m = busy_map(3)
    out, into = share.PeerLink(), share.PeerLink()
    receive.decode_share(as_share(share.encode_share(m, out, s), m.time), into, s).commit(into)
    kept = dict(out.ref_out)
    for layer in ("occupancy", "pheromone"):
        grid = m.layer(layer)
        r, c = (int(v[0]) for v in np.nonzero(grid.allocated))
        grid.version[r, c] += 1
    m.time += 1
    enc = share.encode_share(m, out, s)
    occ = ("occupancy", c + m.occupancy.grid.tx0, r + m.occupancy.grid.ty0)
    assert occ in kept and out.ref_out[occ][0] is kept[occ][0]
    assert out.ref_out[occ][1] == m.time
    assert all(k[0] == "pheromone" for k in out.ref_out if out.ref_out[k][0] is not kept[k][0])
    dec = receive.decode_share(as_share(enc, m.time), into, s)
    dec.commit(into)
    for key, (blob, _) in out.ref_out.items():
        step = share.layer_step(key[0], s)
        np.testing.assert_array_equal(share._unpack(blob, key[0], TC, True, step),
                                      share._unpack(into.ref_in[key][0], key[0], TC, True, step))


@pytest.mark.parametrize("step", [2, 4, 8])
def test_block_codes_are_each_blocks_largest_code(step):
    """A tile's, a stack's and a stack of stacks' block codes: each block's largest code."""
    rng = np.random.default_rng(step)
    side = TC // step
    for shape in [(TC, TC), (5, TC, TC), (2, 3, TC, TC)]:
        q = rng.integers(0, 256, size=shape, dtype=np.uint8)
        want = q.reshape(*shape[:-2], side, step, side, step).max(axis=(-3, -1))
        got = share.block_codes(q, step)
        assert got.dtype == np.uint8 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)


def test_a_link_pickled_before_the_decode_stacks_restores_without_them():
    """A checkpoint's link that holds no stacks of its fresh tiles reads them one by one."""
    import pickle

    m = busy_map(3)
    out, into = share.PeerLink(), share.PeerLink()
    receive.decode_share(as_share(share.encode_share(m, out, S), m.time), into, S).commit(into)
    want = receive.take_unmerged(pickle.loads(pickle.dumps(into)), m.time, S)
    state = dict(into.__dict__)
    del state["fresh_stacks"]
    old = share.PeerLink.__new__(share.PeerLink)
    old.__setstate__(state)
    assert old.fresh_stacks == {}
    got = receive.take_unmerged(old, m.time, S)
    assert list(got) == list(want)
    for layer, (keys, qs) in got.items():
        assert keys == want[layer][0]
        np.testing.assert_array_equal(qs, want[layer][1])


@pytest.mark.parametrize("step", [1, 4])
def test_kept_trace_and_coarse_pheromone_tiles_are_bits_and_blocks(step):
    """Packed, a trace tile is kept as its bits and a coarse pheromone tile as its block
    codes and known bits (no compressor), each read back exactly; a tile those forms
    can not hold is refused, not kept wrong. Occupancy, and pheromone cell by cell, stay
    zstd frames."""
    rng = np.random.default_rng(9)
    side = TC // 4
    trace = rng.integers(0, 2, size=(5, TC, TC), dtype=np.uint8)
    codes = rng.integers(1, 256, size=(5, side, side), dtype=np.uint8)
    known = rng.random((5, TC, TC)) < 0.6
    coarse = np.where(known, np.repeat(np.repeat(codes, 4, axis=1), 4, axis=2), 0)
    coarse = coarse.astype(np.uint8)
    blobs = share._pack_stack(trace, True, "trace", step)
    assert [len(b) for b in blobs] == [TC * TC // 8] * 5
    np.testing.assert_array_equal(share._unpack_stack(blobs, "trace", TC, True, step), trace)
    blobs = share._pack_stack(coarse, True, "pheromone", step)
    if step > 1:
        assert [len(b) for b in blobs] == [side * side + TC * TC // 8] * 5
    else:
        assert all(b.startswith(b"\x28\xb5\x2f\xfd") for b in blobs)  # zstd frames
    np.testing.assert_array_equal(share._unpack_stack(blobs, "pheromone", TC, True, step),
                                  coarse)
    for blob, t in zip(blobs, coarse, strict=True):
        assert share._pack(t.tobytes(), True, "pheromone", step) == blob
        np.testing.assert_array_equal(share._unpack(blob, "pheromone", TC, True, step), t)
    with pytest.raises(ValueError, match="0 and 1"):
        share._pack_stack(trace * 2, True, "trace", step)
    if step > 1:
        rough = coarse.copy()
        rough[0, 0, 0], rough[0, 0, 1] = 7, 9  # two codes in one block
        with pytest.raises(ValueError, match="coarse"):
            share._pack_stack(rough, True, "pheromone", step)
