"""The receiving side of a share (`swarm.core.share` codes them): decode it against the copy
of the peer's map this robot keeps, and take the tiles that wait to be merged.

A share's items are decoded layer by layer, all of a layer's at once: the differences are
added to the kept tiles in one array operation, the pheromone blocks spread over their known
cells in another. Each tile comes out as the item-by-item decode gives it, and a malformed
share is refused naming the first item that is wrong, as that decode would.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from itertools import repeat
from typing import cast

import numpy as np

from swarm.core.errors import MessageError
from swarm.core.messages import Share
from swarm.core.settings import Settings
from swarm.core.share import (
    DIFF,
    QDTYPES,
    RAW,
    PeerLink,
    _pack_stack,
    _unpack_stack,
    aged_stack,
    block_codes,
    dequantise,
    expand_blocks,
    expand_coded,
    layer_step,
    packs,
)
from swarm.core.tiles import Tile, TileKey, decode_broadcast_list, decode_tile_list

PeerCodes = dict[str, tuple[list[tuple[int, int]], np.ndarray]]  # layer -> (tx, ty), codes


@dataclass(frozen=True)
class Decoded:
    """A decoded share: its quantised tiles (at `map_time`) and the copy of the peer's
    map it leaves."""

    quantised: dict[TileKey, np.ndarray]
    ref_in: dict[TileKey, tuple[bytes, int]]
    seq: int
    map_time: int
    settings: Settings
    # per layer the share's tiles as decoded, stacked (n, tc, tc), and their keys in order
    stacks: dict[str, tuple[list[TileKey], np.ndarray]] = field(default_factory=dict)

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
        link.fresh_stacks = self.stacks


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
        kept = [key for key in mine if key not in fresh]
        stack = link.fresh_stacks.get(layer)
        if not kept and stack is not None and len(stack[0]) == len(mine):
            # the layer's tiles are the last share's, all of them: its stack, in key order
            # (one gather, not a stack of one view per tile)
            place = {key: n for n, key in enumerate(stack[0])}
            qs = stack[1][[place[key] for key in mine]]
        elif kept:
            blobs = [link.ref_in[key][0] for key in kept]
            unpacked = dict(zip(kept, _unpack_stack(blobs, layer, tc, packed,
                                                    layer_step(layer, settings)), strict=True))
            qs = np.stack([fresh[key][0] if key in fresh else unpacked[key] for key in mine])
        else:
            qs = np.stack([fresh[key][0] for key in mine])
        # the one layer that ages
        qs = aged_stack(layer, qs, [link.ref_in[key][1] for key in mine], map_time, settings)
        out[layer] = ([(key[1], key[2]) for key in mine], qs)
    link.unmerged.clear()
    link.fresh = {}
    link.fresh_stacks = {}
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


def _layer_tiles(layer: str, cells: list[bytes], diff: list[int], bases: np.ndarray | None,
                 settings: Settings) -> np.ndarray:
    """One layer's items as tiles (n, tc, tc): `cells` the items' bytes, `diff` the
    positions of the differences and `bases` the kept tiles they are added to, as those
    read now (a difference is modular, as the sender took it)."""
    tc = settings.tile_cells
    step = layer_step(layer, settings)
    n = len(cells)
    if step == 1:
        q = np.frombuffer(b"".join(cells), dtype=QDTYPES[layer]).reshape(n, tc, tc).copy()
        if diff:
            q[diff] += cast(np.ndarray, bases)
        return q
    side = tc // step
    nb = side * side
    items = np.frombuffer(b"".join(cells), dtype=np.uint8).reshape(n, -1)
    if not diff:
        return expand_blocks(items, step, tc)
    codes = items[:, :nb].reshape(n, side, side).copy()
    codes[diff] += block_codes(cast(np.ndarray, bases), step)
    return expand_coded(codes, items[:, nb:], step, tc)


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
    keys: list[TileKey] = [(item[0], item[1], item[2]) for item in body]
    for i, item in enumerate(body):
        if item[3] == DIFF and keys[i] not in ref:
            # the first wrong item is the one named: a bad trace tile before this one wins
            _check_trace(body, keys, i, ref, settings)
            raise MessageError("delta-base", f"tile {i}: difference to a tile this robot "
                               "never received; asking for a full share")
    qs: list[np.ndarray | None] = [None] * len(body)
    stacks: dict[str, tuple[list[TileKey], np.ndarray]] = {}
    blobs: list[bytes | None] = [None] * len(body)  # each item's tile as the copy keeps it
    for layer in QDTYPES:
        idx = [i for i, key in enumerate(keys) if key[0] == layer]
        if not idx:
            continue
        diff = [n for n, i in enumerate(idx) if body[i][3] == DIFF]
        step = layer_step(layer, settings)
        bases = None
        if diff:
            kept = [ref[keys[idx[n]]] for n in diff]
            bases = aged_stack(layer, _unpack_stack([k[0] for k in kept], layer, tc, packed,
                                                    step),
                               [k[1] for k in kept], map_time, settings)
        tiles = _layer_tiles(layer, [body[i][4] for i in idx], diff, bases, settings)
        if layer == "trace":
            bad = np.flatnonzero((tiles > 1).reshape(len(idx), -1).any(axis=1))
            if bad.size:
                raise MessageError("value", f"tile {idx[int(bad[0])]}: trace values must be "
                                   "0 or 1")
        for n, i in enumerate(idx):
            qs[i] = tiles[n]
        stacks[layer] = ([keys[i] for i in idx], tiles)
        for i, blob in zip(idx, _pack_stack(tiles, packed, layer, step), strict=True):
            blobs[i] = blob
    quantised = cast("dict[TileKey, np.ndarray]", dict(zip(keys, qs, strict=True)))
    new_ref = dict(ref)
    new_ref.update(zip(keys, zip(cast("list[bytes]", blobs), repeat(map_time)), strict=False))
    return Decoded(quantised, new_ref, seq, map_time, settings, stacks)


def _check_trace(body: list[list], keys: list[TileKey], upto: int,
                 ref: dict[TileKey, tuple[bytes, int]], settings: Settings) -> None:
    """Raise the trace-value error of the first trace item before item `upto` whose tile
    holds anything but 0 and 1 (`upto`: the first difference to a tile never received)."""
    idx = [i for i in range(upto) if keys[i][0] == "trace"]
    if not idx:
        return
    diff = [n for n, i in enumerate(idx) if body[i][3] == DIFF]
    tc = settings.tile_cells
    bases = (_unpack_stack([ref[keys[idx[n]]][0] for n in diff], "trace", tc, packs(settings))
             if diff else None)
    tiles = _layer_tiles("trace", [body[i][4] for i in idx], diff, bases, settings)
    bad = np.flatnonzero((tiles > 1).reshape(len(idx), -1).any(axis=1))
    if bad.size:
        raise MessageError("value", f"tile {idx[int(bad[0])]}: trace values must be 0 or 1")
