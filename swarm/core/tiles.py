"""Map tiles: the one tile type, which tiles changed, and the one validating tile-list decoder.

A robot's layers are tiled grids (`swarm.core.grid`). Whatever carries tiles, a share to a
peer (`swarm.core.share`) or a map snapshot for the log (`swarm.core.snapshot`), is a zstd
frame holding a msgpack list of `[layer, tx, ty, (kind,) cells]`; a broadcast share (the
`radio` exchange) holds `[recipients, items]`, each item tagged with who it is for.
`decode_tile_list` and `decode_broadcast_list` cap the decompressed size and check every
item's shape, layer, indices, kind and size alike, so a malformed block raises
`MessageError` and nothing else.
"""

from __future__ import annotations

import io
import threading
from collections.abc import Iterable
from typing import NamedTuple

import msgpack
import numpy as np
import zstandard

from swarm.core import kernels
from swarm.core.errors import MessageError
from swarm.core.maps import LAYERS, RobotMap

TileKey = tuple[str, int, int]  # layer, tx, ty
# a layer's cells as values: log-odds, tau at the map's time (NaN unknown), visited 0/1
LAYER_DTYPES: dict[str, np.dtype] = {
    "occupancy": np.dtype("<f4"),
    "pheromone": np.dtype("<f4"),
    "trace": np.dtype("u1"),
}
MAX_TILES = 100_000  # tiles in one block
MAX_INDEX = 1_000_000  # |tx|, |ty|


class Tile(NamedTuple):
    """One tile of a layer: its index in the layer's tile lattice and its cells [iy, ix]."""

    layer: str
    tx: int
    ty: int
    values: np.ndarray


# A zstandard (de)compressor holds one native context and must not be used by two threads
# at once (an experiment reads several trials' logs in threads): one pair per thread.
_ZSTD = threading.local()


def _compressor(level: int) -> zstandard.ZstdCompressor:
    per_level = getattr(_ZSTD, "compressors", None)
    if per_level is None:
        per_level = _ZSTD.compressors = {}
    c = per_level.get(level)
    if c is None:
        c = per_level[level] = zstandard.ZstdCompressor(level=level)
    return c


def _decompressor() -> zstandard.ZstdDecompressor:
    d = getattr(_ZSTD, "decompressor", None)
    if d is None:
        d = _ZSTD.decompressor = zstandard.ZstdDecompressor()
    return d


def compress(data: bytes, level: int = 3) -> bytes:
    """zstd-compress `data` at `level`, with this thread's compressor."""
    return _compressor(level).compress(data)


def compress_each(rows: np.ndarray, level: int = 3) -> list[bytes]:
    """`compress` of each row of a 2-D uint8 array, in one call to the compressor (each
    row its own frame, the same bytes as row by row)."""
    n, size = rows.shape
    if n == 0:
        return []
    seg = np.empty((n, 2), dtype=np.uint64)
    seg[:, 0] = np.arange(n, dtype=np.uint64) * np.uint64(size)
    seg[:, 1] = size
    buf = zstandard.BufferWithSegments(np.ascontiguousarray(rows).reshape(-1).data,
                                       seg.tobytes())
    out = _compressor(level).multi_compress_to_buffer(buf)
    return [out[i].tobytes() for i in range(n)]


def decompress_own_each(blobs: list[bytes]) -> bytes:
    """The frames of `blobs` (this process's own) decompressed and joined."""
    dec = _decompressor().decompress
    return b"".join([dec(b) for b in blobs])


def decompress_own(blob: bytes) -> bytes:
    """Decompress a frame this process made itself (no cap: not for received data)."""
    return _decompressor().decompress(blob)


def decompress_capped(blob: bytes, cap: int) -> bytes:
    """Decompress one zstd frame, refusing output larger than `cap` bytes (bombs)."""
    if not isinstance(blob, (bytes, bytearray, memoryview)):
        raise MessageError("tiles", "compressed block is not bytes")
    out = bytearray()
    try:
        with _decompressor().stream_reader(io.BytesIO(bytes(blob))) as reader:
            while True:
                chunk = reader.read(min(1 << 20, cap + 1 - len(out)))
                if not chunk:
                    break
                out += chunk
                if len(out) > cap:
                    raise MessageError("oversized", f"decompressed tiles exceed {cap} bytes")
    except zstandard.ZstdError as exc:
        raise MessageError("zstd", f"bad compressed block: {exc}") from None
    return bytes(out)


def encode_tile_list(body: list[list], level: int = 3) -> bytes:
    """A list of `[layer, tx, ty, (kind,) cells]` items, packed and compressed."""
    return compress(msgpack.packb(body, use_bin_type=True), level)


def _check_item(i: int, item: object, sizes: dict[str, int], kinds: tuple[int, ...]) -> None:
    """Raise the MessageError that names what is wrong with item `i` of a tile list."""
    width = 5 if kinds else 4
    shape = "[layer, tx, ty, kind, cells]" if kinds else "[layer, tx, ty, cells]"
    if not (isinstance(item, list) and len(item) == width):
        raise MessageError("shape", f"tile {i} is not {shape}")
    layer, tx, ty = item[0], item[1], item[2]
    if not isinstance(layer, str) or layer not in sizes:
        raise MessageError("value", f"tile {i}: unknown layer {layer!r}")
    if kinds and (type(item[3]) is not int or item[3] not in kinds):
        raise MessageError("value", f"tile {i}: bad kind {item[3]!r}")
    for name, v in (("tx", tx), ("ty", ty)):
        if isinstance(v, bool) or not isinstance(v, int) or abs(v) > MAX_INDEX:
            raise MessageError("value", f"tile {i}: bad {name} {v!r}")
    cells = item[-1]
    if not isinstance(cells, bytes):
        raise MessageError("type", f"tile {i}: cells are not bytes")
    if len(cells) != sizes[layer]:
        raise MessageError("shape", f"tile {i}: {len(cells)} bytes, expected {sizes[layer]}")


def decode_tile_list(blob: bytes, cap: int, sizes: dict[str, int],
                     kinds: tuple[int, ...] = ()) -> list[list]:
    """The items of a tile list, each checked: `[layer, tx, ty, cells]`, or with `kinds`
    `[layer, tx, ty, kind, cells]`, where `sizes` gives each layer's cell bytes per tile.

    Raises MessageError naming the first item that is malformed or repeats a tile.
    """
    body = _unpack_capped(blob, cap)
    if not isinstance(body, list):
        raise MessageError("shape", "tiles must be a list")
    return _checked_items(body, sizes, kinds)


def encode_broadcast_list(recipients: list[list[int]], body: list[list],
                          level: int = 3) -> bytes:
    """One tile list for several recipients: `[recipients, items]`, each item
    `[r, layer, tx, ty, kind, cells]` meant for the robots of `recipients[r]`."""
    return compress(msgpack.packb([recipients, body], use_bin_type=True), level)


def decode_broadcast_list(blob: bytes, cap: int, sizes: dict[str, int],
                          kinds: tuple[int, ...], robot: int) -> list[list]:
    """The items of a broadcast tile list meant for `robot`, as `[layer, tx, ty, kind,
    cells]` and each checked as `decode_tile_list` does; the others are not looked at."""
    top = _unpack_capped(blob, cap)
    if not (isinstance(top, list) and len(top) == 2 and isinstance(top[0], list)
            and isinstance(top[1], list)):
        raise MessageError("shape", "a broadcast must be [recipients, tiles]")
    groups, items = top
    if type(groups) is list and type(items) is list:  # msgpack's own lists: the fast path
        fast = kernels.broadcast_items(groups, items, robot, sizes, kinds, MAX_TILES, MAX_INDEX)
        if fast is not None:
            return fast
    if len(groups) > MAX_TILES or len(items) > MAX_TILES:
        raise MessageError("oversized", f"a broadcast exceeds {MAX_TILES} tiles")
    mine = []
    for r, group in enumerate(groups):
        if not (isinstance(group, list) and all(type(j) is int for j in group)):
            raise MessageError("value", f"recipients {r} is not a list of robot ids")
        mine.append(robot in group)
    body = []
    for i, item in enumerate(items):
        if not (isinstance(item, list) and item and type(item[0]) is int
                and 0 <= item[0] < len(groups)):
            raise MessageError("shape", f"tile {i} is not [recipients, layer, tx, ty, kind, "
                               "cells]")
        if mine[item[0]]:
            body.append(item[1:])
    return _checked_items(body, sizes, kinds)


def _unpack_capped(blob: bytes, cap: int) -> object:
    raw = decompress_capped(blob, cap)
    try:
        return msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError("msgpack", f"tiles are not msgpack: {exc}") from None


def _checked_items(body: list, sizes: dict[str, int], kinds: tuple[int, ...]) -> list[list]:
    if len(body) > MAX_TILES:
        raise MessageError("oversized", f"{len(body)} tiles exceed {MAX_TILES}")
    width = 5 if kinds else 4
    seen: set[TileKey] = set()
    for i, item in enumerate(body):
        # one test for a well-formed item (msgpack gives exact lists, ints, str and bytes);
        # anything else goes through the checks that name what is wrong
        if not (type(item) is list and len(item) == width and type(item[1]) is int
                and type(item[2]) is int and -MAX_INDEX <= item[1] <= MAX_INDEX
                and -MAX_INDEX <= item[2] <= MAX_INDEX and type(item[-1]) is bytes
                and type(item[0]) is str and len(item[-1]) == sizes.get(item[0], -1)
                and (not kinds or (type(item[3]) is int and item[3] in kinds))):
            _check_item(i, item, sizes, kinds)
        key = (item[0], item[1], item[2])
        if key in seen:
            raise MessageError("value", f"tile {i}: duplicate tile {key[0]} ({key[1]}, {key[2]})")
        seen.add(key)
    return body


def changed_blocks(robot: RobotMap, since: dict[TileKey, int] | None = None,
                   layers: tuple[str, ...] = LAYERS) -> tuple[dict[str, tuple[list[tuple[int, int]], np.ndarray]],
                              dict[TileKey, int]]:
    """Per layer of `layers`, the tiles whose version differs from `since` (all tiles when
    None) as (their (tx, ty) in row-major order, their values stacked (n, tc, tc) in
    `LAYER_DTYPES`), and every tile's version (of those layers).

    Pheromone tiles are evaluated at the map's time, so the receiver needs no stamps. The
    tiles are gathered in one fancy-indexing step per layer (not one copy per tile).
    """
    blocks: dict[str, tuple[list[tuple[int, int]], np.ndarray]] = {}
    versions: dict[TileKey, int] = {}
    pm = robot.pheromone
    for layer in layers:
        grid = robot.layer(layer)
        tc = grid.tile_cells
        rows, cols = np.nonzero(grid.allocated)
        vers = grid.version[rows, cols].tolist()
        keep_r: list[int] = []
        keep_c: list[int] = []
        keys: list[tuple[int, int]] = []
        for r, c, ver in zip(rows.tolist(), cols.tolist(), vers, strict=True):
            key = (layer, c + grid.tx0, r + grid.ty0)
            versions[key] = ver
            if since is not None and since.get(key) == ver:
                continue
            keep_r.append(r)
            keep_c.append(c)
            keys.append((key[1], key[2]))
        tr, tcs = grid.allocated.shape
        vals = grid.data.reshape(tr, tc, tcs, tc)[keep_r, :, keep_c, :]
        if layer == "pheromone" and keys:
            pm.stamp.match_layout(grid)
            st = pm.stamp.data.reshape(tr, tc, tcs, tc)[keep_r, :, keep_c, :]
            vals = vals * pm.decay(robot.time - st)
        blocks[layer] = (keys, vals.astype(LAYER_DTYPES[layer]))
    return blocks, versions


def by_layer(tiles: Iterable[Tile]) -> dict[str, list[Tile]]:
    """{layer: its tiles}, in the order they came."""
    out: dict[str, list[Tile]] = {}
    for tile in tiles:
        out.setdefault(tile.layer, []).append(tile)
    return out
