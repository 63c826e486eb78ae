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

In swarms of PACK_FROM_ROBOTS robots and more those copies are kept zstd-compressed, tile
by tile (`_pack`): a robot holds two per peer, which in a large swarm is most of an agent's
memory; in smaller swarms they are small and stay raw, which costs less CPU.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from swarm.core.errors import MessageError
from swarm.core.maps import RobotMap
from swarm.core.messages import Share
from swarm.core.settings import Settings
from swarm.core.tiles import (
    Tile,
    TileKey,
    changed_blocks,
    compress,
    decode_broadcast_list,
    decode_tile_list,
    decompress_own,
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


def _pack(raw: bytes, packed: bool = True) -> bytes:
    """A kept copy's tile (its quantised cells' bytes), compressed when `packed`."""
    return compress(raw, REF_LEVEL) if packed else raw


def _unpack(blob: bytes, layer: str, tc: int, packed: bool = True) -> np.ndarray:
    """The quantised tile (tc, tc) of a kept copy (read-only)."""
    raw = decompress_own(blob) if packed else blob
    return np.frombuffer(raw, dtype=QDTYPES[layer]).reshape(tc, tc)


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
    want_full: bool = False  # i could not decode j's last share: ask j for a full one
    peer_wants_full: bool = False  # j asked i for a full share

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
        step = settings.pheromone_share_step if layer == "pheromone" else 1
        if step > 1:
            vals = coarse(vals, step)
        q = quantise(layer, vals, settings.l_max)  # (n, tc, tc), all tiles at once
        refs = [None if full else link.ref_out.get((layer, tx, ty)) for tx, ty in keys]
        known = [(i, r) for i, r in enumerate(refs) if r is not None]
        have = [i for i, _ in known]
        diff: dict[int, np.ndarray | None] = {}  # tile index -> its diff (None: unchanged)
        if have:
            ref_q = np.stack([_unpack(r[0], layer, tc, packed) for _, r in known])
            ref_t = [r[1] for _, r in known]
            aged = aged_stack(layer, ref_q, ref_t, now, settings)
            d = q[have] - aged  # modular
            changed = d.reshape(len(have), -1).any(axis=1)
            if step > 1:  # a block's difference, beside the cells known now
                d = block_codes(q[have], step) - block_codes(aged, step)
            diff = {i: d[n] if changed[n] else None for n, i in enumerate(have)}
        for i, (tx, ty) in enumerate(keys):
            raw = q[i].tobytes()
            new_ref[(layer, tx, ty)] = (_pack(raw, packed), now)  # the peer's copy from now on
            if i not in diff:
                cells = (block_codes(q[i], step) if step > 1 else q[i]).tobytes()
                body.append([layer, tx, ty, RAW, cells + _known_bits(q[i], step)])
            elif (di := diff[i]) is not None:
                body.append([layer, tx, ty, DIFF, di.tobytes() + _known_bits(q[i], step)])
    return body, new_ref, versions, full


def encode_broadcast(robot: RobotMap, links: dict[int, PeerLink], settings: Settings,
                     full_size: Callable[[], int]) -> dict[int, Encoded]:
    """One share for all of `links`' peers (the `radio` exchange): each peer's items are
    those of its own `encode_body`, and an item several peers get alike goes once.

    Every peer's `Encoded` has the same blob (with its own tile count, base and seq; the
    links advance as with `encode_share`), so a receiver decodes exactly the tiles a share
    of its own would have carried: `decode_share` picks the items tagged with its id."""
    records: dict[tuple, list[int]] = {}  # an item -> its recipients, in first-seen order
    heads: dict[int, tuple[int, int, int]] = {}  # peer -> (tiles, base, seq)
    # peers whose copies of this map are one object (they got the same shares) get the
    # same items: coded once, and the copy they are left with stays one object
    coded: dict[tuple[int, int] | None, tuple] = {}
    versions = None  # every tile's version now: the same for every peer
    for j in sorted(links):
        link = links[j]
        full = link.sends_whole
        same = None if full else (id(link.ref_out), id(link.versions_out))
        if same not in coded:
            items, new_ref, vers, _ = _body_items(robot, link, settings)
            versions = vers if versions is None else versions
            coded[same] = (items, new_ref, versions, full)
        body = _advance(link, *coded[same])
        for item in body.items:
            records.setdefault(tuple(item), []).append(j)
        heads[j] = (len(body.items), body.base, body.seq)
    groups: dict[tuple[int, ...], int] = {}
    items = [[groups.setdefault(tuple(to), len(groups)), *item] for item, to in records.items()]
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
    return q.reshape(*q.shape[:-2], side, step, side, step).max(axis=(-3, -1))


def _known_bits(q: np.ndarray, step: int) -> bytes:
    """The known cells of a quantised coarse tile as a bitmap (nothing at step 1)."""
    return np.packbits(q != 0).tobytes() if step > 1 else b""


def _spread(codes: np.ndarray, bits: bytes, tc: int) -> np.ndarray:
    """A coarse tile from its block codes and its known-cell bitmap."""
    step = tc // codes.shape[0]
    known = np.unpackbits(np.frombuffer(bits, dtype=np.uint8), count=tc * tc).reshape(tc, tc)
    full = np.repeat(np.repeat(codes, step, axis=0), step, axis=1)
    return np.where(known.astype(bool), full, np.uint8(0))


def _cells(layer: str, cells: bytes, tc: int, settings: Settings,
           base: np.ndarray | None = None) -> np.ndarray:
    """A received item's cells as a (tc, tc) tile: a difference is added to `base`, the
    copy's tile as it reads now (pheromone blocks are spread over their known cells)."""
    step = settings.pheromone_share_step if layer == "pheromone" else 1
    if step == 1:
        q = np.frombuffer(cells, dtype=QDTYPES[layer]).reshape(tc, tc)
        return q if base is None else base + q
    side = tc // step
    codes = np.frombuffer(cells[:side * side], dtype=np.uint8).reshape(side, side)
    if base is not None:
        codes = block_codes(base, step) + codes  # modular, as the sender took it
    return _spread(codes, cells[side * side:], tc)


def full_map_bytes(robot: RobotMap, settings: Settings) -> int:
    """Bytes the whole map would cost in the same quantised, compressed form."""
    blocks, _ = changed_blocks(robot, None)
    body = []
    for layer, (keys, vals) in blocks.items():
        q = quantise(layer, vals, settings.l_max)
        body += [[layer, tx, ty, RAW, q[i].tobytes()] for i, (tx, ty) in enumerate(keys)]
    return len(encode_tile_list(body))


@dataclass(frozen=True)
class Decoded:
    """A decoded share: its quantised tiles (at `map_time`) and the copy of the peer's
    map it leaves."""

    quantised: dict[TileKey, np.ndarray]
    ref_in: dict[TileKey, tuple[bytes, int]]
    seq: int
    map_time: int
    settings: Settings

    @property
    def tiles(self) -> list[Tile]:
        """The share's tiles as float values, in the order they came."""
        return _dequantised(list(self.quantised), list(self.quantised.values()), self.settings)

    def commit(self, link: PeerLink) -> None:
        """Make this share the link's copy of the peer's map, its tiles waiting to be
        merged (once the share is accepted, not before)."""
        link.ref_in, link.ref_in_seq, link.want_full = self.ref_in, self.seq, False
        link.unmerged.update(self.quantised)
        # the copy's new tiles unpacked, for `take_unmerged` in this tick (a merge deferred
        # by the schedule unpacks them then): what `ref_in` holds, not a second state
        link.fresh = {key: (q, self.map_time) for key, q in self.quantised.items()}


def _dequantised(keys: list[TileKey], qs: list[np.ndarray], settings: Settings) -> list[Tile]:
    """Float tiles of quantised ones, dequantised layer by layer."""
    out: list[Tile | None] = [None] * len(keys)
    for layer in QDTYPES:
        idx = [i for i, key in enumerate(keys) if key[0] == layer]
        if idx:
            vals = dequantise(layer, np.stack([qs[i] for i in idx]), settings.l_max)
            for n, i in enumerate(idx):
                out[i] = Tile(layer, keys[i][1], keys[i][2], vals[n])
    return cast("list[Tile]", out)  # every index was filled: each key's layer is in QDTYPES


PeerCodes = dict[str, tuple[list[tuple[int, int]], np.ndarray]]  # layer -> (tx, ty), codes


def take_unmerged(link: PeerLink, map_time: int, settings: Settings) -> PeerCodes:
    """The peer's tiles that changed since i last merged it, quantised, per layer: their
    (tx, ty) and their codes stacked (n, tc, tc), pheromone aged to `map_time`
    (`code_values` reads them; `integration.merge_codes` merges them as they are).

    The receiver keeps an exact copy of the peer's map (`ref_in`), so shares it decodes
    but may not merge yet (Algorithm 1's schedule) lose nothing: their tiles wait here.
    """
    keys = sorted(link.unmerged)
    tc = settings.tile_cells
    fresh = link.fresh
    packed = packs(settings)
    out: PeerCodes = {}
    for layer in QDTYPES:
        mine = [key for key in keys if key[0] == layer]
        if not mine:
            continue
        qs = np.stack([fresh[key][0] if key in fresh else
                       _unpack(link.ref_in[key][0], layer, tc, packed) for key in mine])
        # the one layer that ages
        qs = aged_stack(layer, qs, [link.ref_in[key][1] for key in mine], map_time, settings)
        out[layer] = ([(key[1], key[2]) for key in mine], qs)
    link.unmerged.clear()
    link.fresh = {}
    return out


@functools.lru_cache(maxsize=8)
def code_values(l_max: float) -> tuple[np.ndarray, np.ndarray]:
    """What each of the 256 codes reads as: occupancy log-odds (float32) and pheromone tau
    (float64 of the float32 value, NaN unknown): `dequantise` of the codes themselves, so
    a table lookup gives the bits that dequantising a tile does."""
    q = np.arange(256, dtype=np.uint8)
    occ = dequantise("occupancy", q, l_max)
    ph = dequantise("pheromone", q, l_max).astype(np.float64)
    occ.setflags(write=False)
    ph.setflags(write=False)
    return occ, ph


def code_tiles(codes: PeerCodes, settings: Settings) -> list[Tile]:
    """Float tiles of quantised ones (`take_unmerged`'s), layer by layer."""
    out = []
    for layer, (keys, qs) in codes.items():
        vals = dequantise(layer, qs, settings.l_max)
        out += [Tile(layer, tx, ty, vals[n]) for n, (tx, ty) in enumerate(keys)]
    return out


def item_sizes(settings: Settings) -> dict[str, int]:
    """Bytes of one share item's cells per layer: a byte a cell; for the pheromone layer in
    blocks (`pheromone_share_step`), a byte a block and a bit a cell."""
    tc = settings.tile_cells
    sizes = {layer: tc * tc for layer in QDTYPES}
    step = settings.pheromone_share_step
    if step > 1:  # a code a block, and a bit a cell for the cells known
        sizes["pheromone"] = (tc // step) ** 2 + (tc * tc + 7) // 8
    return sizes


def decode_share(share: Share, link: PeerLink, settings: Settings) -> Decoded:
    """Float tiles of a peer's share and the new copy of its map; `link` is not changed
    (call `Decoded.commit`), so a forged share can not disturb the real one's decoding.

    Raises MessageError when the share is malformed or coded against a copy this robot
    does not have (reason `delta-base`: the caller then asks the peer for a full share).
    """
    base, seq, map_time = share.base, share.seq, share.map_time
    if base >= 0 and base != link.ref_in_seq:
        raise MessageError("delta-base", f"share coded against copy {base}, this robot has "
                           f"{link.ref_in_seq}; asking for a full share")
    tc = settings.tile_cells
    packed = packs(settings)
    sizes = item_sizes(settings)
    if settings.exchange == "radio":
        body = decode_broadcast_list(share.tiles, settings.max_message_bytes, sizes,
                                     (RAW, DIFF), share.to)
    else:
        body = decode_tile_list(share.tiles, settings.max_message_bytes, sizes,
                                kinds=(RAW, DIFF))
    ref = {} if base < 0 else link.ref_in
    updates: dict[TileKey, np.ndarray] = {}  # the peer's new tiles (quantised)
    qs: list[np.ndarray] = []  # the peer's quantised tiles, in body order
    keys: list[TileKey] = []
    aging: list[tuple[int, np.ndarray, int]] = []  # pheromone differences: (i, copy, since)
    cells_of: dict[int, bytes] = {}  # the pheromone differences' cells, added after aging
    for i, (layer, tx, ty, kind, cells) in enumerate(body):
        key = (layer, tx, ty)
        if kind == DIFF:
            prev = ref.get(key)
            if prev is None:
                raise MessageError("delta-base", f"tile {i}: difference to a tile this robot "
                                   "never received; asking for a full share")
            prev_q = _unpack(prev[0], layer, tc, packed)
            if layer == "pheromone" and map_time > prev[1]:
                aging.append((i, prev_q, prev[1]))  # evaporated below, all at once
                cells_of[i] = cells
                q = prev_q  # a placeholder until then
            else:
                q = _cells(layer, cells, tc, settings, prev_q)
        else:
            q = _cells(layer, cells, tc, settings)
        if layer == "trace" and np.any(q > 1):
            raise MessageError("value", f"tile {i}: trace values must be 0 or 1")
        updates[key] = q
        qs.append(q)
        keys.append(key)
    if aging:
        old = aged_stack("pheromone", np.stack([a[1] for a in aging]), [a[2] for a in aging],
                         map_time, settings)
        for n, (i, _, _) in enumerate(aging):
            qs[i] = _cells("pheromone", cells_of[i], tc, settings, old[n])
            updates[keys[i]] = qs[i]
    new_ref = dict(ref)
    new_ref.update((key, (_pack(q.tobytes(), packed), map_time)) for key, q in updates.items())
    return Decoded(dict(zip(keys, qs, strict=True)), new_ref, seq, map_time, settings)

