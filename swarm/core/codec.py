"""Tile deltas on the wire: which tiles changed since the last share, zstd-compressed.

A tile block is a zstd frame holding a msgpack list of [layer, tx, ty, raw cells]. Layers
travel as float32 log-odds (occupancy), float32 tau at the sender's map time (pheromone,
NaN unknown) and uint8 (trace). Decoding caps the decompressed size and checks every tile,
so a malformed block raises `MessageError` and nothing else.
"""

from __future__ import annotations

import io
import threading
from dataclasses import dataclass, field

import msgpack
import numpy as np
import zstandard

from swarm.core.errors import MessageError
from swarm.core.maps import LAYERS, RobotMap

LAYER_DTYPES: dict[str, np.dtype] = {
    "occupancy": np.dtype("<f4"),
    "pheromone": np.dtype("<f4"),
    "trace": np.dtype("u1"),
}

Tile = tuple[str, int, int, np.ndarray]  # layer, tx, ty, values [iy, ix]
TileKey = tuple[str, int, int]

# zstandard's (de)compressor objects must not be used by two threads at once (they hold
# one native context; concurrent use crashed `swarm experiment --jobs 2` with SIGSEGV in
# backend_c while two trials' summaries were read): one pair per thread.
_ZSTD = threading.local()


def _compressor(level: int = 3) -> zstandard.ZstdCompressor:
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
    return _compressor(level).compress(data)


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


SNAPSHOT_LEVEL = 1  # the log's map snapshots: 30 % less CPU than level 3 for 3 % more bytes


def encode_tiles(tiles: list[Tile], level: int = 3) -> bytes:
    """Pack and compress tiles (an empty list gives a valid, tiny block)."""
    body = [[layer, int(tx), int(ty), np.ascontiguousarray(v, dtype=LAYER_DTYPES[layer]).tobytes()]
            for layer, tx, ty, v in tiles]
    return compress(msgpack.packb(body, use_bin_type=True), level)


def _check_tile(i: int, item: object, sizes: dict[str, int]) -> None:
    """Raise the MessageError that names what is wrong with tile `i` of a block."""
    if not (isinstance(item, list) and len(item) == 4):
        raise MessageError("shape", f"tile {i} is not [layer, tx, ty, cells]")
    layer, tx, ty, cells = item
    if not isinstance(layer, str) or layer not in LAYER_DTYPES:
        raise MessageError("value", f"tile {i}: unknown layer {layer!r}")
    for name, v in (("tx", tx), ("ty", ty)):
        if isinstance(v, bool) or not isinstance(v, int) or abs(v) > 1_000_000:
            raise MessageError("value", f"tile {i}: bad {name} {v!r}")
    if not isinstance(cells, bytes):
        raise MessageError("type", f"tile {i}: cells are not bytes")
    if len(cells) != sizes[layer]:
        raise MessageError("shape", f"tile {i}: {len(cells)} bytes, expected {sizes[layer]}")


def decode_tiles(blob: bytes, tile_cells: int, cap: int, max_tiles: int = 100_000) -> list[Tile]:
    """Inverse of `encode_tiles`; validates layer names, indices and tile sizes."""
    raw = decompress_capped(blob, cap)
    try:
        body = msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError("msgpack", f"tiles are not msgpack: {exc}") from None
    if not isinstance(body, list):
        raise MessageError("shape", "tiles must be a list")
    if len(body) > max_tiles:
        raise MessageError("oversized", f"{len(body)} tiles exceed {max_tiles}")
    out: list[Tile] = []
    seen: set[TileKey] = set()
    cells_of: dict[str, list[bytes]] = {name: [] for name in LAYER_DTYPES}
    first: dict[str, list[int]] = {name: [] for name in LAYER_DTYPES}  # body index per tile
    sizes = {name: tile_cells * tile_cells * dt.itemsize for name, dt in LAYER_DTYPES.items()}
    for i, item in enumerate(body):
        # one test for a well-formed tile (msgpack gives exact lists, ints, str and bytes);
        # anything else goes through the checks that name what is wrong
        if not (type(item) is list and len(item) == 4 and type(item[1]) is int
                and type(item[2]) is int and -1_000_000 <= item[1] <= 1_000_000
                and -1_000_000 <= item[2] <= 1_000_000 and type(item[3]) is bytes
                and type(item[0]) is str and len(item[3]) == sizes.get(item[0], -1)):
            _check_tile(i, item, sizes)
        layer, tx, ty, cells = item
        if (layer, tx, ty) in seen:
            raise MessageError("value", f"tile {i}: duplicate tile {layer} ({tx}, {ty})")
        seen.add((layer, tx, ty))
        cells_of[layer].append(cells)
        first[layer].append(i)
        out.append((layer, tx, ty, None))  # type: ignore[arg-type]
    # the values, checked layer by layer in one pass each (the first bad tile is named)
    for layer, chunks in cells_of.items():
        if not chunks:
            continue
        vals = np.frombuffer(b"".join(chunks), dtype=LAYER_DTYPES[layer]).reshape(
            len(chunks), tile_cells, tile_cells)
        flat = vals.reshape(len(chunks), -1)
        if layer == "occupancy":
            bad, why = ~np.isfinite(flat).all(axis=1), "non-finite occupancy"
        elif layer == "pheromone":
            bad = ~(np.isnan(flat) | ((flat >= 0) & (flat <= 1))).all(axis=1)
            why = "pheromone outside [0, 1]"
        else:
            bad, why = (flat > 1).any(axis=1), "trace values must be 0 or 1"
        if bad.any():
            raise MessageError("value", f"tile {first[layer][int(np.argmax(bad))]}: {why}")
        for n, i in enumerate(first[layer]):
            out[i] = (*out[i][:3], vals[n])  # type: ignore[assignment]
    return out


def group_tiles(tiles: list[Tile]) -> dict[str, list[tuple[int, int, np.ndarray]]]:
    """{layer: [(tx, ty, values)]} for `integration.merge_tiles`."""
    out: dict[str, list[tuple[int, int, np.ndarray]]] = {}
    for layer, tx, ty, v in tiles:
        out.setdefault(layer, []).append((tx, ty, v))
    return out


def map_blocks(robot: RobotMap, since: dict[TileKey, int] | None = None,
               layers: tuple[str, ...] = LAYERS
               ) -> tuple[dict[str, tuple[list[tuple[int, int]], np.ndarray]],
                          dict[TileKey, int]]:
    """Per layer of `layers`, the tiles whose version differs from `since` (all tiles when
    None) as (their (tx, ty) in row-major order, their values stacked (n, tc, tc) in the
    layer's wire dtype), and every tile's version (of those layers).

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


def map_tiles(robot: RobotMap, since: dict[TileKey, int] | None = None,
              layers: tuple[str, ...] = LAYERS) -> tuple[list[Tile], dict[TileKey, int]]:
    """Tiles whose version differs from `since` (all tiles when None), and their versions
    (`map_blocks` as a list of (layer, tx, ty, values))."""
    blocks, versions = map_blocks(robot, since, layers)
    tiles = [(layer, tx, ty, vals[i]) for layer, (keys, vals) in blocks.items()
             for i, (tx, ty) in enumerate(keys)]
    return tiles, versions


@dataclass
class DeltaTracker:
    """Per peer, the tile versions last sent to it (DESIGN section 6)."""

    sent: dict[int, dict[TileKey, int]] = field(default_factory=dict)

    def delta(self, robot: RobotMap, peer: int, *, full: bool = False,
              layers: tuple[str, ...] = LAYERS) -> tuple[bytes, int, dict[TileKey, int]]:
        """(compressed delta block, tile count, versions to commit once sent); `full`
        sends every tile (a keyframe); `layers`: only these layers' changed tiles."""
        tiles, versions = map_tiles(robot, None if full else self.sent.get(peer),
                                    LAYERS if full else layers)
        return encode_tiles(tiles, SNAPSHOT_LEVEL), len(tiles), versions

    def commit(self, peer: int, versions: dict[TileKey, int],
               layers: tuple[str, ...] = LAYERS) -> None:
        """The versions of a sent delta of `layers`: they replace what was known of those."""
        if set(layers) >= set(LAYERS):
            self.sent[peer] = versions
            return
        known = {key: v for key, v in self.sent.get(peer, {}).items() if key[0] not in layers}
        known.update(versions)
        self.sent[peer] = known


def full_map_size(robot: RobotMap) -> int:
    """Bytes a whole compressed map would cost on the wire (for the comparison figure)."""
    tiles, _ = map_tiles(robot, None)
    return len(encode_tiles(tiles))


class TileMap:
    """A robot's map rebuilt from its snapshots (keyframe: all tiles; else: changed tiles).

    This is how the recorder and the metrics see a robot's map: exactly the values it
    published, in its own frame.
    """

    FILL = {"occupancy": 0.0, "pheromone": np.nan, "trace": 0}

    def __init__(self, tile_cells: int, cell_size: float, rho: float = 0.0):
        self.tile_cells = tile_cells
        self.cell_size = cell_size
        self.keep = 1.0 - rho
        self.tiles: dict[str, dict[tuple[int, int], np.ndarray]] = {n: {} for n in LAYERS}
        self.sent_at: dict[tuple[int, int], int] = {}  # pheromone tile -> its map time
        self.time = -1  # map time of the latest snapshot

    def apply(self, tiles: list[Tile], keyframe: bool, map_time: int) -> None:
        if keyframe:
            self.tiles = {n: {} for n in LAYERS}
            self.sent_at = {}
        for layer, tx, ty, vals in tiles:
            self.tiles[layer][(tx, ty)] = vals
            if layer == "pheromone":
                self.sent_at[(tx, ty)] = map_time
        self.time = map_time

    def dense(self, layer: str) -> tuple[np.ndarray, tuple[float, float]]:
        """[iy, ix] array over the layer's tile box and its lower-left corner [m]."""
        tiles = self.tiles[layer]
        dt = LAYER_DTYPES[layer]
        tc = self.tile_cells
        if not tiles:
            return np.full((0, 0), self.FILL[layer], dtype=dt), (0.0, 0.0)
        txs = [k[0] for k in tiles]
        tys = [k[1] for k in tiles]
        tx0, ty0 = min(txs), min(tys)
        arr = np.full(((max(tys) - ty0 + 1) * tc, (max(txs) - tx0 + 1) * tc), self.FILL[layer],
                      dtype=dt)
        for (tx, ty), vals in tiles.items():
            r, c = (ty - ty0) * tc, (tx - tx0) * tc
            if layer == "pheromone":  # evaporate tiles not re-sent since an older snapshot
                lag = max(self.time - self.sent_at.get((tx, ty), self.time), 0)
                vals = (vals * self.keep ** lag).astype(dt) if lag else vals
            arr[r:r + tc, c:c + tc] = vals
        return arr, (tx0 * tc * self.cell_size, ty0 * tc * self.cell_size)

    def layers(self) -> dict[str, tuple[np.ndarray, tuple[float, float]]]:
        return {n: self.dense(n) for n in LAYERS}
