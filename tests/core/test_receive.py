"""The receiving side of shares (swarm/core/receive.py): the layer-at-once decode against
an item-by-item one, on shares of randomized maps through deltas and evaporation, and the
refusals naming the first wrong item."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from swarm.core import receive, share
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.maps import beam_angles
from swarm.core.messages import Share
from swarm.core.settings import Settings
from swarm.core.tiles import compress, decode_tile_list, decompress_own

pytestmark = pytest.mark.unit


def as_share(enc: share.Encoded, map_time: int) -> Share:
    return Share(t=max(map_time, 0), sender=1, to=0, pose=(0.0, 0.0, 0.0), bearing=0.0,
                 map_time=map_time, tiles=enc.blob, tile_count=enc.tiles,
                 full_bytes=enc.full_bytes, seq=enc.seq, base=enc.base, want_full=False)


def item_by_item(sh: Share, link: share.PeerLink, s: Settings) -> dict:
    """The quantised tiles of a share decoded one item at a time (the plain form)."""
    tc, packed = s.tile_cells, share.packs(s)
    body = decode_tile_list(sh.tiles, s.max_message_bytes, receive.item_sizes(s), (0, 1))
    ref = {} if sh.base < 0 else link.ref_in
    out = {}
    for layer, tx, ty, kind, cells in body:
        step = s.pheromone_share_step if layer == "pheromone" else 1
        base = None
        if kind == share.DIFF:
            blob, since = ref[(layer, tx, ty)]
            base = share.aged_stack(layer, share._unpack(blob, layer, tc, packed, step)[None],
                                    [since], sh.map_time, s)[0]
        if step == 1:
            q = np.frombuffer(cells, dtype=np.uint8).reshape(tc, tc)
            q = q if base is None else base + q
        else:
            side = tc // step
            codes = np.frombuffer(cells[:side * side], dtype=np.uint8).reshape(side, side)
            if base is not None:
                codes = share.block_codes(base, step) + codes
            known = np.unpackbits(np.frombuffer(cells[side * side:], dtype=np.uint8),
                                  count=tc * tc).reshape(tc, tc).astype(bool)
            q = np.where(known, np.repeat(np.repeat(codes, step, 0), step, 1), np.uint8(0))
        out[(layer, tx, ty)] = q.tobytes()
    return out


def walk(m, rng: np.random.Generator, t: int) -> None:
    """One random step of a map: a scan, the trace, a deposit."""
    pose = Pose2D(rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-math.pi, math.pi))
    angles = beam_angles(m.settings)
    ranges = rng.uniform(0.3, m.settings.laser_range * 1.2, angles.size)
    m.occupancy.update_from_scan(pose, ranges, angles)
    m.trace.mark(pose)
    m.pheromone.deposit(t, pose, ranges, angles)
    m.time = t


@pytest.mark.parametrize("step, robots", [(1, 2), (4, 2), (4, 20), (2, 20)])
@pytest.mark.parametrize("seed", range(3))
def test_layer_at_once_decode_equals_item_by_item(seed, step, robots):
    """Full shares, then differences against copies several ticks old (so kept pheromone
    ages before a difference is added): every tile, and the copy left, the same bytes."""
    from swarm.core.maps import RobotMap

    s = Settings(robots=robots, exchange="paper", pheromone_share_step=step)
    rng = np.random.default_rng(seed)
    m = RobotMap(s)
    out, into = share.PeerLink(), share.PeerLink()
    t = 0
    kinds = set()
    for _ in range(5):
        for _ in range(int(rng.integers(1, 4))):
            t += int(rng.integers(1, 30))
            walk(m, rng, t)
        enc = share.encode_share(m, out, s)
        sh = as_share(enc, m.time)
        kinds |= {item[3] for item in msgpack.unpackb(decompress_own(enc.blob))}
        want = item_by_item(sh, into, s)
        dec = receive.decode_share(sh, into, s)
        assert list(dec.quantised) == list(want)
        assert {k: q.tobytes() for k, q in dec.quantised.items()} == want
        dec.commit(into)
        assert into.ref_in == out.ref_out
    assert kinds == {share.RAW, share.DIFF}


S = Settings(robots=2, exchange="paper")
TC = S.tile_cells


def _share(items: list[list], base: int = -1) -> Share:
    blob = compress(msgpack.packb(items, use_bin_type=True))
    return as_share(share.Encoded(blob, len(items), base, base + 1, 0), 0)


def _refusal(items: list[list], link: share.PeerLink, base: int = -1) -> MessageError:
    with pytest.raises(MessageError) as exc:
        receive.decode_share(_share(items, base), link, S)
    return exc.value


def test_the_first_wrong_item_is_named():
    """A trace tile holding a 2 and a difference to a tile never received: whichever comes
    first is the refusal's reason."""
    link = share.PeerLink()
    ok = bytes(TC * TC)
    bad = bytes([2]) + bytes(TC * TC - 1)
    nothing_kept = ["occupancy", 5, 5, share.DIFF, ok]
    trace_bad = ["trace", 0, 0, share.RAW, bad]
    first = _refusal([["trace", 1, 0, share.RAW, ok], trace_bad, nothing_kept], link)
    assert first.reason == "value" and "tile 1" in str(first)
    second = _refusal([nothing_kept, trace_bad], link)
    assert second.reason == "delta-base" and "tile 0" in str(second)
    # a trace difference that sums to a 2 on the kept copy is as wrong as a raw 2
    one = bytes([1]) + bytes(TC * TC - 1)
    receive.decode_share(_share([["trace", 0, 0, share.RAW, one]]), link, S).commit(link)
    third = _refusal([["trace", 0, 0, share.DIFF, one], nothing_kept], link, base=0)
    assert third.reason == "value" and "tile 0" in str(third)
