"""The `radio` exchange: one broadcast per tick for every peer due (swarm/core/share.py)."""

from __future__ import annotations

import copy

import msgpack
import numpy as np
import pytest

from swarm.core import receive, share
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.maps import beam_angles
from swarm.core.messages import Share
from swarm.core.tiles import compress, decode_broadcast_list, decompress_own
from tests.core.sample_maps import CAP, S, busy_map

pytestmark = pytest.mark.unit

PAPER, RADIO = S.replace(exchange="paper"), S.replace(exchange="radio")
SIZES = receive.item_sizes(S)


def wire(enc: share.Encoded, to: int, map_time: int) -> Share:
    return Share(t=map_time, sender=1, to=to, pose=(0.0, 0.0, 0.0), bearing=0.0,
                 map_time=map_time, tiles=enc.blob, tile_count=enc.tiles,
                 full_bytes=enc.full_bytes, seq=enc.seq, base=enc.base, want_full=False)


def received(enc: share.Encoded, to: int, link: share.PeerLink, map_time: int,
             settings) -> tuple:
    """What peer `to` holds after decoding and merging a share: its tiles, copy, merge."""
    dec = receive.decode_share(wire(enc, to, map_time), link, settings)
    dec.commit(link)
    merged = receive.take_unmerged(link, map_time, settings)
    return ({k: q.tobytes() for k, q in dec.quantised.items()},
            {k: (share._unpack(b, k[0], S.tile_cells, False).tobytes(), t)
             for k, (b, t) in link.ref_in.items()},
            [(layer, keys, qs.tobytes()) for layer, (keys, qs) in merged.items()],
            link.ref_in_seq)


def test_each_peer_decodes_what_its_own_share_would_carry():
    """Peers with different histories (a first share, one coded against the last round,
    one against an older round) take from one broadcast exactly what the paper's
    one-share-per-peer exchange gives them, and the sender's links end up the same."""
    m = busy_map(3)
    angles = beam_angles(S)
    peers = (2, 3, 4)
    out = {ex: {j: share.PeerLink() for j in peers} for ex in ("paper", "radio")}
    into = {ex: {j: share.PeerLink() for j in peers} for ex in ("paper", "radio")}
    rounds = [(3, 4), (3,), (2, 3, 4), (2, 3, 4)]
    for step, due in enumerate(rounds):
        paper = {j: share.encode_share(m, out["paper"][j], PAPER) for j in due}
        radio = share.encode_broadcast(m, {j: out["radio"][j] for j in due}, RADIO,
                                       lambda: share.full_map_bytes(m, RADIO))
        assert len({enc.blob for enc in radio.values()}) == 1, "one blob for every peer"
        for j in due:
            assert (radio[j].tiles, radio[j].base, radio[j].seq) == \
                (paper[j].tiles, paper[j].base, paper[j].seq)
            got = received(radio[j], j, into["radio"][j], m.time, RADIO)
            want = received(paper[j], j, into["paper"][j], m.time, PAPER)
            assert got == want, f"round {step}, peer {j}"
            assert out["radio"][j].ref_out == out["paper"][j].ref_out
        # peers coded alike share one copy of this map (round 0: both got the whole map),
        # and every peer of a broadcast one table of tile versions
        assert (out["radio"][3].ref_out is out["radio"][4].ref_out) == (step == 0)
        assert len({id(out["radio"][j].versions_out) for j in due}) == 1
        if step == 3:  # every peer was synced by round 2: their items coincide
            blob = next(iter(radio.values())).blob
            assert len(blob) < 0.5 * sum(len(e.blob) for e in paper.values())
        pose = Pose2D(1.0 + step, 0.5 * step, 0.3 * step)
        m.occupancy.update_from_scan(pose, np.full(S.laser_beams, 3.0), angles)
        m.pheromone.deposit(m.time + 1, pose, np.full(S.laser_beams, 3.0), angles)
        m.trace.mark(pose)
        m.time += 20


def _broadcast_peer_by_peer(m, links, settings) -> bytes:
    """`encode_broadcast`'s blob with every peer's items recorded one peer at a time."""
    records: dict[tuple, list[int]] = {}
    coded: dict = {}
    for j in sorted(links):
        link = links[j]
        same = None if link.sends_whole else (id(link.ref_out), id(link.versions_out))
        if same not in coded:
            coded[same] = share._body_items(m, link, settings)
        for item in share._advance(link, *coded[same]).items:
            records.setdefault(tuple(item), []).append(j)
    groups: dict[tuple[int, ...], int] = {}
    items = [[groups.setdefault(tuple(to), len(groups)), *item] for item, to in records.items()]
    return share.encode_broadcast_list([list(g) for g in groups], items)


def test_a_broadcast_records_each_group_once_as_peer_by_peer():
    """Peers in several groups (coded alike within each, some items alike across them):
    the blob and every link come out as recording each peer's items one by one does."""
    m = busy_map(3)
    angles = beam_angles(S)
    links = {j: share.PeerLink() for j in range(2, 9)}
    rounds = [(2, 3, 4, 5), (2, 3), (4, 6), (2, 3, 4, 5, 6, 7, 8), (3, 5, 8), (2, 3, 4, 5, 6, 7, 8)]
    seen_groups = set()
    for step, due in enumerate(rounds):
        mine = {j: links[j] for j in due}
        theirs = copy.deepcopy(mine)  # the same sharing of copies between the links
        enc = share.encode_broadcast(m, mine, RADIO, lambda: 0)
        want = _broadcast_peer_by_peer(m, theirs, RADIO)
        assert next(iter(enc.values())).blob == want, f"round {step}"
        for j in due:
            assert mine[j].ref_out == theirs[j].ref_out and mine[j].out_seq == theirs[j].out_seq
        groups, _ = msgpack.unpackb(decompress_own(want))
        seen_groups.add(len(groups))
        pose = Pose2D(1.0 + step, 0.5 * step, 0.3 * step)
        m.occupancy.update_from_scan(pose, np.full(S.laser_beams, 3.0), angles)
        m.trace.mark(pose)
        m.time += 20
    assert max(seen_groups) >= 3, "some broadcast had items for several groups"


def test_a_broadcast_carries_an_item_the_peers_get_alike_once():
    m = busy_map(3)
    links = {j: share.PeerLink() for j in range(2, 7)}
    enc = share.encode_broadcast(m, links, RADIO, lambda: 0)
    one = share.encode_share(m, share.PeerLink(), PAPER)
    blob = enc[2].blob
    assert len(blob) < 1.05 * len(one.blob)
    groups, items = msgpack.unpackb(decompress_own(blob))
    assert groups == [[2, 3, 4, 5, 6]] and len(items) == one.tiles
    # a robot the broadcast is not meant for finds nothing in it
    assert decode_broadcast_list(blob, CAP, SIZES, (share.RAW, share.DIFF), 9) == []
    assert len(decode_broadcast_list(blob, CAP, SIZES, (share.RAW, share.DIFF), 4)) == one.tiles


@pytest.mark.parametrize(("top", "reason"), [
    ([[1]], "shape"),
    ({"a": 1}, "shape"),
    ([[[0]], [[1, "trace", 0, 0, 0, b"x"]]], "shape"),  # no such recipient group
    ([[[0]], [["0", "trace", 0, 0, 0, b"x"]]], "shape"),
    ([[[0, "a"]], []], "value"),
    ([[[0]], [[0, "trace", 0, 0, 0, b"x"]]], "shape"),  # the item itself: 1 byte of cells
    ([[[0]], [[0, "nope", 0, 0, 0, b"x" * 1024]]], "value"),
])
def test_a_malformed_broadcast_is_refused_with_its_reason(top, reason):
    blob = compress(msgpack.packb(top, use_bin_type=True))
    with pytest.raises(MessageError) as err:
        decode_broadcast_list(blob, CAP, SIZES, (share.RAW, share.DIFF), 0)
    assert err.value.reason == reason


def test_an_item_for_another_robot_is_not_looked_at():
    """Robot 0 checks only its own items: a bad one for robot 5 is not its business."""
    good = [0, "trace", 0, 0, share.RAW, bytes(1024)]
    blob = compress(msgpack.packb([[[0], [5]], [good, [1, "trace", 0, 0, 9, b""]]],
                                  use_bin_type=True))
    assert decode_broadcast_list(blob, CAP, SIZES, (share.RAW, share.DIFF), 0) == [good[1:]]
