"""Shares between two robots: quantised tiles, coded against what the peer already has.

A share carries only the tiles whose version changed since the last share to that peer
(docs/design.md, map deltas), and each of those as the difference from the copy the peer holds
(modular, on a quantised form), so a tile that changed a little costs almost nothing
after zstd. The first share to a peer, and any share after the peer asked to resync,
carries every tile in full.

Quantised forms: occupancy log-odds -> int8 (l * 127 / l_max, 0 = unknown); pheromone
tau -> uint8 (0 = unknown, 1 + tau * 254); trace -> uint8. Pheromone copies are
evaporated to the share's map time on both sides before differencing (both sides compute
the same numbers), so evaporation alone never makes a tile differ. Both sides keep the copy
of the last exchange (`seq`); a share says which copy it is coded against (`base`), and a
receiver whose copy is not that one drops the share and asks for a full one next time,
so a lost share or a restart never corrupts a map silently.

With the `radio` exchange (the default) a robot's shares of one tick go out as one
broadcast (`encode_broadcast`): each peer's items are coded exactly as its own share's
would be, and an item that several peers get alike (the same tile, kind and bytes, so the
same result whatever copy they hold) is carried once, tagged with the peers it is for. A
receiver takes only the items tagged with its id, so it decodes the same tiles as with
the `paper` exchange (one share per peer) and every map comes out the same.

In swarms of PACK_FROM_ROBOTS robots and more those copies are kept packed, tile by tile
(`_pack_stack`): a robot holds two per peer, which in a large swarm is most of an agent's
memory; in smaller swarms they are small and stay raw, which costs less CPU. Packed, a
trace tile is kept as bits and a coarse pheromone tile as its block codes and known bits
(about as many bytes as zstd leaves, at no compressor's cost); occupancy is zstd-compressed.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm.core.maps import RobotMap
from swarm.core.settings import Settings
from swarm.core.tiles import (
    TileKey,
    changed_blocks,
    compress_each,
    decompress_own_each,
    encode_broadcast_list,
    encode_tile_list,
)

QDTYPES: dict[str, np.dtype] = {
    "occupancy": np.dtype("u1"),  # int8 two's complement, stored unsigned for modular maths
    "pheromone": np.dtype("u1"),
    "trace": np.dtype("u1"),
}
RAW, DIFF = 0, 1
PH_STEPS = 254.0
REF_LEVEL = -1  # zstd level of the kept copies: the fastest that still halves them
PACK_FROM_ROBOTS = 8  # from this swarm size on, the kept copies are stored compressed


def packs(settings: Settings) -> bool:
    """Whether this run's robots keep their copies of the last exchange compressed."""
    return settings.robots >= PACK_FROM_ROBOTS


def layer_step(layer: str, settings: Settings) -> int:
    """The block side a layer's tiles are shared and kept in (coarse: pheromone only)."""
    return settings.pheromone_share_step if layer == "pheromone" else 1


def _pack(raw: bytes, packed: bool = True, layer: str = "occupancy", step: int = 1) -> bytes:
    """A kept copy's tile (its quantised cells' bytes) in its kept form (`_pack_stack`)."""
    if not packed:
        return raw
    tc = int(round(math.sqrt(len(raw))))
    q = np.frombuffer(raw, dtype=QDTYPES[layer]).reshape(1, tc, tc)
    return _pack_stack(q, packed, layer, step)[0]


def _unpack(blob: bytes, layer: str, tc: int, packed: bool = True, step: int = 1
            ) -> np.ndarray:
    """The quantised tile (tc, tc) of a kept copy (read-only)."""
    return _unpack_stack([blob], layer, tc, packed, step)[0]


def _pack_stack(q: np.ndarray, packed: bool = True, layer: str = "occupancy",
                step: int = 1) -> list[bytes]:
    """The kept form of each tile of a stack (n, tc, tc) of quantised tiles of `layer`
    (pheromone coarse in blocks of `step`), all tiles in one call (a tile is small, so a
    call per tile would cost most of it). Packed: trace cells (0 or 1) as bits; coarse
    pheromone as the block codes and the known cells' bits, as a share carries them;
    occupancy zstd-compressed. Each form holds the tile exactly (ValueError otherwise)."""
    n = len(q)
    if not packed:
        return [t.tobytes() for t in q]
    if not n:
        return []
    flat = q.reshape(n, -1)
    if layer == "trace":
        if flat.max() > 1:
            raise ValueError("a trace tile holds a value other than 0 and 1")
        rows = np.packbits(flat, axis=1)
    elif layer == "pheromone" and step > 1:
        codes = block_codes(q, step)
        rows = np.concatenate([codes.reshape(n, -1), np.packbits(flat != 0, axis=1)], axis=1)
        if not np.array_equal(expand_blocks(rows, step, q.shape[-1]), q):
            raise ValueError(f"a pheromone tile is not coarse in blocks of {step}")
    else:
        return compress_each(flat, REF_LEVEL)
    size = rows.shape[1]
    data = rows.tobytes()
    return [data[i:i + size] for i in range(0, n * size, size)]


def _unpack_stack(blobs: list[bytes], layer: str, tc: int, packed: bool = True,
                  step: int = 1) -> np.ndarray:
    """The quantised tiles (n, tc, tc) of a kept copy's `blobs` (read-only), stacked."""
    n = len(blobs)
    if packed and layer == "trace":
        rows = np.frombuffer(b"".join(blobs), dtype=np.uint8).reshape(n, -1)
        return np.unpackbits(rows, axis=1, count=tc * tc).reshape(n, tc, tc)
    if packed and layer == "pheromone" and step > 1:
        rows = np.frombuffer(b"".join(blobs), dtype=np.uint8).reshape(n, -1)
        return expand_blocks(rows, step, tc)
    raw = decompress_own_each(blobs) if packed else b"".join(blobs)
    return np.frombuffer(raw, dtype=QDTYPES[layer]).reshape(n, tc, tc)


def expand_blocks(items: np.ndarray, step: int, tc: int) -> np.ndarray:
    """Quantised coarse tiles (n, tc, tc) from rows (n, ...) of each tile's block codes
    ((tc / step) ** 2 bytes) then its known cells' bits: a known cell holds its block's
    code, an unknown one 0."""
    n = len(items)
    side = tc // step
    codes = items[:, :side * side].reshape(n, side, side)
    return expand_coded(codes, items[:, side * side:], step, tc)


def expand_coded(codes: np.ndarray, bits: np.ndarray, step: int, tc: int) -> np.ndarray:
    """`expand_blocks` of block codes (n, side, side) and bit rows (n, tc * tc / 8)."""
    n = len(codes)
    known = np.unpackbits(bits, axis=1, count=tc * tc).reshape(n, tc, tc)  # 0 or 1
    return np.repeat(np.repeat(codes, step, axis=1), step, axis=2) * known


@functools.lru_cache(maxsize=256)
def _aging_table(lag: int, rho: float, l_max: float) -> np.ndarray:
    """What each of the 256 quantised pheromone values reads as after `lag` ticks of
    evaporation: the dequantise, evaporate, quantise of the cells themselves, done once on
    the 256 values (the same IEEE operations, so the same bits as cell by cell)."""
    q = np.arange(256, dtype=np.uint8)
    vals = dequantise("pheromone", q, l_max).astype(np.float64)
    table = quantise("pheromone", vals * (1.0 - rho) ** lag, l_max)
    table.setflags(write=False)
    return table


def aged_stack(layer: str, qs: np.ndarray, since: list[int], now: int,
               settings: Settings) -> np.ndarray:
    """A stack of a copy's quantised tiles (n, tc, tc), each made at its own `since`, as
    they read at `now` (pheromone evaporates, nothing else): a 256-entry table per lag."""
    if layer != "pheromone" or not len(since):
        return qs
    lags = [now - t for t in since]
    if max(lags) <= 0:
        return qs
    out = qs.copy()
    for lag in sorted(set(lags)):
        if lag <= 0:
            continue
        table = _aging_table(lag, settings.rho, settings.l_max)
        idx = [i for i, g in enumerate(lags) if g == lag]
        out[idx] = table[qs[idx]]
    return out


def quantise(layer: str, values: np.ndarray, l_max: float) -> np.ndarray:
    """Float tile -> its quantised (unsigned) form."""
    if layer == "occupancy":
        q = np.rint(np.clip(values, -l_max, l_max) * (127.0 / l_max)).astype(np.int8)
        return q.view(np.uint8)
    if layer == "pheromone":
        out = (1 + np.rint(np.clip(np.nan_to_num(values, nan=0.0), 0.0, 1.0) * PH_STEPS))
        out = out.astype(np.uint8)
        out[np.isnan(values)] = 0
        return out
    return np.asarray(values, dtype=np.uint8)


def dequantise(layer: str, q: np.ndarray, l_max: float) -> np.ndarray:
    """Quantised tile -> float values in the layer's map dtype."""
    if layer == "occupancy":
        return (q.view(np.int8).astype(np.float32) * np.float32(l_max / 127.0))
    if layer == "pheromone":
        out = (q.astype(np.float64) - 1.0) / PH_STEPS
        out[q == 0] = np.nan
        return out.astype(np.float32)
    return q.astype(np.uint8)


@dataclass
class PeerLink:
    """What robot i knows of its exchanges with one peer j."""

    out_seq: int = 0  # seq of the next share i sends j
    # j's copy of i's map: quantised tile (`_pack`ed) and the map time it was sent at
    ref_out: dict[TileKey, tuple[bytes, int]] = field(default_factory=dict)
    ref_out_seq: int = -1  # seq that copy is at (-1: none)
    versions_out: dict[TileKey, int] = field(default_factory=dict)
    ref_in: dict[TileKey, tuple[bytes, int]] = field(default_factory=dict)  # i's copy of j's
    ref_in_seq: int = -1
    unmerged: set[TileKey] = field(default_factory=set)  # tiles of ref_in not merged yet
    # the last committed share's tiles, unpacked: ref_in's values for those keys
    fresh: dict[TileKey, tuple[np.ndarray, int]] = field(default_factory=dict, repr=False)
    # those tiles as decoded: per layer their keys and their stack (n, tc, tc)
    fresh_stacks: dict[str, tuple[list[TileKey], np.ndarray]] = field(default_factory=dict,
                                                                     repr=False)
    want_full: bool = False  # i could not decode j's last share: ask j for a full one
    peer_wants_full: bool = False  # j asked i for a full share

    def __setstate__(self, state: dict) -> None:
        # a link pickled without the stacks reads its fresh tiles one by one
        self.__dict__.update({"fresh_stacks": {}, **state})

    @property
    def sends_whole(self) -> bool:
        """i's next share to j is its whole map: j holds no copy, or asked for one."""
        return self.ref_out_seq < 0 or self.peer_wants_full


@dataclass(frozen=True)
class Encoded:
    """One encoded share: its bytes, how many tiles it carries, the copy it is coded
    against (`base`, `seq`) and what the same map would cost sent whole."""

    blob: bytes
    tiles: int
    base: int
    seq: int
    full_bytes: int  # the same map sent whole, quantised and compressed


@dataclass(frozen=True)
class Body:
    """One peer's share before compression: its items and the copies it is coded against."""

    items: list[list]
    base: int
    seq: int
    full: bool


def encode_share(robot: RobotMap, link: PeerLink, settings: Settings,
                 full_size: Callable[[], int] | None = None) -> Encoded:
    """The delta for one peer, advancing the link as if the peer received it.

    `full_size` gives the whole map's size for the comparison figure (a caller sharing
    with several peers in one tick computes it once); by default it is computed here."""
    body = encode_body(robot, link, settings)
    blob = encode_tile_list(body.items)
    full_bytes = len(blob) if body.full else (full_size() if full_size is not None
                                              else full_map_bytes(robot, settings))
    return Encoded(blob, len(body.items), body.base, body.seq, full_bytes)


def encode_body(robot: RobotMap, link: PeerLink, settings: Settings) -> Body:
    """The items of the delta for one peer, advancing the link as if the peer received it."""
    return _advance(link, *_body_items(robot, link, settings))


def _advance(link: PeerLink, items: list[list], new_ref: dict[TileKey, tuple[bytes, int]],
             versions: dict[TileKey, int], full: bool) -> Body:
    """The link after a share of `items` that leaves the peer's copy at `new_ref`."""
    base = -1 if full else link.ref_out_seq
    seq = link.out_seq
    link.ref_out, link.ref_out_seq, link.versions_out = new_ref, seq, versions
    link.out_seq += 1
    link.peer_wants_full = False
    return Body(items, base, seq, full)


def _body_items(robot: RobotMap, link: PeerLink, settings: Settings
                ) -> tuple[list[list], dict[TileKey, tuple[bytes, int]], dict[TileKey, int], bool]:
    """A delta's items for one peer, the copy of the map they leave the peer, the tile
    versions that copy is at, and whether the delta is a whole map; `link` is not changed."""
    full = link.sends_whole
    blocks, versions = changed_blocks(robot, None if full else link.versions_out)
    body = []
    new_ref = {} if full else dict(link.ref_out)
    now = robot.time
    tc = settings.tile_cells
    packed = packs(settings)
    for layer, (keys, vals) in blocks.items():
        if not keys:
            continue
        step = layer_step(layer, settings)
        if step > 1:
            vals = coarse(vals, step)
        q = quantise(layer, vals, settings.l_max)  # (n, tc, tc), all tiles at once
        refs = [None if full else link.ref_out.get((layer, tx, ty)) for tx, ty in keys]
        known = [(i, r) for i, r in enumerate(refs) if r is not None]
        have = [i for i, _ in known]
        diff: dict[int, np.ndarray | None] = {}  # tile index -> its diff (None: unchanged)
        if have:
            ref_q = _unpack_stack([r[0] for _, r in known], layer, tc, packed, step)
            ref_t = [r[1] for _, r in known]
            aged = aged_stack(layer, ref_q, ref_t, now, settings)
            d = q[have] - aged  # modular
            changed = d.reshape(len(have), -1).any(axis=1)
            if step > 1:  # a block's difference, beside the cells known now
                d = block_codes(q[have], step) - block_codes(aged, step)
            diff = {i: d[n] if changed[n] else None for n, i in enumerate(have)}
        # the peer's copy from now on: a tile the peer holds as it is now keeps its bytes
        # (a layer that does not age holds the same cells); the others are packed anew
        same = {} if layer == "pheromone" else {i: r[0] for i, r in known if diff[i] is None}
        todo = [i for i in range(len(keys)) if i not in same]
        fresh = iter(_pack_stack(q[todo] if len(todo) < len(keys) else q, packed, layer, step))
        for i, (tx, ty) in enumerate(keys):
            new_ref[(layer, tx, ty)] = (same[i] if i in same else next(fresh), now)
        # a coarse layer's block codes and known bits, for the whole stack at once
        codes = block_codes(q, step) if step > 1 else q
        bits = _known_bits(q, step)
        for i, (tx, ty) in enumerate(keys):
            if i not in diff:
                body.append([layer, tx, ty, RAW, codes[i].tobytes() + bits[i]])
            elif (di := diff[i]) is not None:
                body.append([layer, tx, ty, DIFF, di.tobytes() + bits[i]])
    return body, new_ref, versions, full


def encode_broadcast(robot: RobotMap, links: dict[int, PeerLink], settings: Settings,
                     full_size: Callable[[], int]) -> dict[int, Encoded]:
    """One share for all of `links`' peers (the `radio` exchange): each peer's items are
    those of its own `encode_body`, and an item several peers get alike goes once.

    Every peer's `Encoded` has the same blob (with its own tile count, base and seq; the
    links advance as with `encode_share`), so a receiver decodes exactly the tiles a share
    of its own would have carried: `decode_share` picks the items tagged with its id."""
    heads: dict[int, tuple[int, int, int]] = {}  # peer -> (tiles, base, seq)
    # peers whose copies of this map are one object (they got the same shares) get the
    # same items: coded once, and the copy they are left with stays one object
    coded: dict[tuple[int, int] | None, tuple] = {}
    peers: dict[tuple[int, int] | None, list[int]] = {}  # such a group -> its peers, ascending
    versions = None  # every tile's version now: the same for every peer
    for j in sorted(links):
        link = links[j]
        full = link.sends_whole
        same = None if full else (id(link.ref_out), id(link.versions_out))
        if same not in coded:
            items, new_ref, vers, _ = _body_items(robot, link, settings)
            versions = vers if versions is None else versions
            coded[same] = (items, new_ref, versions, full)
            peers[same] = []
        body = _advance(link, *coded[same])
        peers[same].append(j)
        heads[j] = (len(body.items), body.base, body.seq)
    # an item -> the groups that get it, in first-seen order (a group's peers all get its
    # items, so an item's recipients are its groups' peers, ascending)
    records: dict[tuple, list[list[int]]] = {}
    for same, group in peers.items():
        for item in coded[same][0]:
            records.setdefault(tuple(item), []).append(group)
    named = {id(g): tuple(g) for g in peers.values()}
    groups: dict[tuple[int, ...], int] = {}
    items = [[groups.setdefault(named[id(to[0])] if len(to) == 1 else
                                tuple(sorted(j for g in to for j in g)), len(groups)), *item]
             for item, to in records.items()]
    blob = encode_broadcast_list([list(g) for g in groups], items)
    whole = full_size()
    return {j: Encoded(blob, n, base, seq, whole) for j, (n, base, seq) in heads.items()}


def coarse(vals: np.ndarray, step: int) -> np.ndarray:
    """Tiles (n, tc, tc) of tau as blocks of `step` x `step` cells, each known cell the
    mean of its block's known cells (unknown cells stay NaN, so that pheromone never
    spreads past where it was laid, however often maps are merged on); the copies both
    sides keep are these, so a share needs one value a block and which cells are known."""
    n, tc, _ = vals.shape
    blocks = vals.reshape(n, tc // step, step, tc // step, step).astype(np.float64)
    known = ~np.isnan(blocks)
    count = known.sum(axis=(2, 4))
    total = np.where(known, blocks, 0.0).sum(axis=(2, 4))
    mean = np.where(count > 0, total / np.maximum(count, 1), np.nan).astype(vals.dtype)
    out = np.repeat(np.repeat(mean, step, axis=1), step, axis=2)
    out[np.isnan(vals)] = np.nan
    return out


def block_codes(q: np.ndarray, step: int) -> np.ndarray:
    """The one code of each `step` x `step` block of quantised coarse tiles (..., tc, tc):
    its known cells all hold it, unknown ones 0, so it is the block's largest."""
    tc = q.shape[-1]
    side = tc // step
    blocks = q.reshape(*q.shape[:-2], side, step, side, step)
    # the largest by `step` elementwise maxima of slices: numpy reduces an axis of a few
    # elements hundreds of times slower
    rows = blocks[..., 0, :, :]
    for k in range(1, step):
        rows = np.maximum(rows, blocks[..., k, :, :])
    out = rows[..., 0]
    for k in range(1, step):
        out = np.maximum(out, rows[..., k])
    return out


def _known_bits(q: np.ndarray, step: int) -> list[bytes]:
    """The known cells of each quantised coarse tile of a stack (n, tc, tc) as a bitmap
    (nothing at step 1)."""
    if step == 1:
        return [b""] * len(q)
    rows = np.packbits(q.reshape(len(q), -1) != 0, axis=1)
    return [row.tobytes() for row in rows]


def full_map_bytes(robot: RobotMap, settings: Settings) -> int:
    """Bytes the whole map would cost in the same quantised, compressed form."""
    blocks, _ = changed_blocks(robot, None)
    body = []
    for layer, (keys, vals) in blocks.items():
        q = quantise(layer, vals, settings.l_max)
        body += [[layer, tx, ty, RAW, q[i].tobytes()] for i, (tx, ty) in enumerate(keys)]
    return len(encode_tile_list(body))
