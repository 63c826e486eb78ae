"""Map snapshots for the log: a robot's changed tiles as values, and its map rebuilt from them.

A snapshot's tiles travel as their values (`LAYER_DTYPES`: float32 log-odds, float32 tau
at the sender's map time with NaN unknown, uint8 trace), so the recorder, the summary and
replay see exactly what the robot held. Every KEYFRAME_EVERY-th snapshot carries every tile
(`swarm.core.robot`); `TileMap` applies keyframes and deltas in order.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from swarm.core.errors import MessageError
from swarm.core.maps import LAYERS, RobotMap
from swarm.core.tiles import (
    LAYER_DTYPES,
    Tile,
    TileKey,
    changed_blocks,
    decode_tile_list,
    encode_tile_list,
)

SNAPSHOT_LEVEL = 1  # zstd level of the log's map snapshots: cheaper than 3, a little larger


def encode_tiles(tiles: list[Tile], level: int = SNAPSHOT_LEVEL) -> bytes:
    """Pack and compress tiles (an empty list gives a valid, tiny block)."""
    return encode_tile_list(
        [[layer, int(tx), int(ty), np.ascontiguousarray(v, dtype=LAYER_DTYPES[layer]).tobytes()]
         for layer, tx, ty, v in tiles], level)


TileBlocks = dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]  # layer -> (tx, ty, values)


def _decode(blob: bytes, tile_cells: int, cap: int) -> tuple[list[list], dict[str, list[int]],
                                                            dict[str, np.ndarray]]:
    """The checked items, the item indices of each layer and each layer's values stacked
    (n, tile_cells, tile_cells), every layer's values checked in one pass."""
    sizes = {name: tile_cells * tile_cells * dt.itemsize for name, dt in LAYER_DTYPES.items()}
    body = decode_tile_list(blob, cap, sizes)
    indices: dict[str, list[int]] = {}
    values: dict[str, np.ndarray] = {}
    for layer, dt in LAYER_DTYPES.items():
        idx = [i for i, item in enumerate(body) if item[0] == layer]
        if not idx:
            continue
        vals = np.frombuffer(b"".join(body[i][3] for i in idx), dtype=dt).reshape(
            len(idx), tile_cells, tile_cells)
        flat = vals.reshape(len(idx), -1)
        if layer == "occupancy":
            bad, why = ~np.isfinite(flat).all(axis=1), "non-finite occupancy"
        elif layer == "pheromone":
            bad = ~(np.isnan(flat) | ((flat >= 0) & (flat <= 1))).all(axis=1)
            why = "pheromone outside [0, 1]"
        else:
            bad, why = (flat > 1).any(axis=1), "trace values must be 0 or 1"
        if bad.any():
            raise MessageError("value", f"tile {idx[int(np.argmax(bad))]}: {why}")
        indices[layer], values[layer] = idx, vals
    return body, indices, values


def decode_tiles(blob: bytes, tile_cells: int, cap: int) -> list[Tile]:
    """Inverse of `encode_tiles`; checks every tile, and each layer's values in one pass."""
    body, indices, values = _decode(blob, tile_cells, cap)
    out: list[Tile | None] = [None] * len(body)
    for layer, idx in indices.items():
        for n, i in enumerate(idx):
            out[i] = Tile(layer, body[i][1], body[i][2], values[layer][n])
    return cast("list[Tile]", out)  # every index was filled: each item has a layer


def decode_tile_blocks(blob: bytes, tile_cells: int, cap: int) -> TileBlocks:
    """`decode_tiles` by layer: {layer: (tx, ty, values (n, tile_cells, tile_cells))}, the
    tiles of each layer in the order they came, for whoever handles a layer at once."""
    body, indices, values = _decode(blob, tile_cells, cap)
    return {layer: (np.array([body[i][1] for i in idx], dtype=np.int64),
                    np.array([body[i][2] for i in idx], dtype=np.int64), values[layer])
            for layer, idx in indices.items()}


def map_tiles(robot: RobotMap, since: dict[TileKey, int] | None = None,
              layers: tuple[str, ...] = LAYERS) -> tuple[list[Tile], dict[TileKey, int]]:
    """Tiles whose version differs from `since` (all tiles when None), and their versions."""
    blocks, versions = changed_blocks(robot, since, layers)
    tiles = [Tile(layer, tx, ty, vals[i]) for layer, (keys, vals) in blocks.items()
             for i, (tx, ty) in enumerate(keys)]
    return tiles, versions


class SnapshotTracker:
    """The tile versions the log last received, so a snapshot carries only what changed."""

    def __init__(self) -> None:
        self.sent: dict[TileKey, int] = {}

    def delta(self, robot: RobotMap, *, full: bool = False,
              layers: tuple[str, ...] = LAYERS) -> tuple[bytes, int, dict[TileKey, int]]:
        """(compressed block, tile count, versions to commit once sent); `full` sends every
        tile (a keyframe); `layers`: only these layers' changed tiles."""
        tiles, versions = map_tiles(robot, None if full else self.sent,
                                    LAYERS if full else layers)
        return encode_tiles(tiles), len(tiles), versions

    def commit(self, versions: dict[TileKey, int], layers: tuple[str, ...] = LAYERS) -> None:
        """The versions of a sent delta of `layers`: they replace what was known of those."""
        if set(layers) >= set(LAYERS):
            self.sent = versions
            return
        known = {key: v for key, v in self.sent.items() if key[0] not in layers}
        known.update(versions)
        self.sent = known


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
        """Take in one snapshot's tiles (a keyframe replaces every tile) at `map_time`."""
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
        """Every layer as `dense` gives it, by name."""
        return {n: self.dense(n) for n in LAYERS}


class TileCanvas:
    """One layer of a robot's map as one dense [iy, ix] array over the box of its tiles,
    kept from snapshot to snapshot: a snapshot writes only the tiles it carries, in one
    assignment, where `TileMap.dense` rebuilds the whole array each time. `dense` gives
    what `TileMap.dense` gives for the same snapshots (tests check it cell for cell).

    `keep` < 1 makes it a pheromone layer: a tile not re-sent since an older snapshot
    evaporates by keep ** (its age in map time), as `TileMap` does.
    """

    def __init__(self, tile_cells: int, cell_size: float, dtype: np.dtype | type,
                 fill: float, keep: float = 1.0):
        self.tile_cells = tile_cells
        self.cell_size = cell_size
        self.dtype = np.dtype(dtype)
        self.fill = fill
        self.keep = keep
        self.clear()

    def clear(self) -> None:
        """Forget every tile (a keyframe follows)."""
        self.box = (0, 0, 0, 0)  # tx0, ty0, tiles across, tiles up
        self.cells = np.full((0, 0), self.fill, dtype=self.dtype)
        self.sent_at = np.zeros((0, 0), dtype=np.int64)  # map time each tile came at
        self.present = np.zeros((0, 0), dtype=bool)

    def _cover(self, txs: np.ndarray, tys: np.ndarray) -> None:
        """Grow the box (never shrink it) to hold these tiles; the old cells move along."""
        x0, y0, nx, ny = self.box
        lo_x, lo_y = int(txs.min()), int(tys.min())
        hi_x, hi_y = int(txs.max()) + 1, int(tys.max()) + 1
        if nx and lo_x >= x0 and lo_y >= y0 and hi_x <= x0 + nx and hi_y <= y0 + ny:
            return
        if nx:
            lo_x, lo_y = min(lo_x, x0), min(lo_y, y0)
            hi_x, hi_y = max(hi_x, x0 + nx), max(hi_y, y0 + ny)
        tc = self.tile_cells
        cells = np.full(((hi_y - lo_y) * tc, (hi_x - lo_x) * tc), self.fill, dtype=self.dtype)
        sent_at = np.zeros((hi_y - lo_y, hi_x - lo_x), dtype=np.int64)
        present = np.zeros((hi_y - lo_y, hi_x - lo_x), dtype=bool)
        if nx:
            r, c = y0 - lo_y, x0 - lo_x
            cells[r * tc:(r + ny) * tc, c * tc:(c + nx) * tc] = self.cells
            sent_at[r:r + ny, c:c + nx] = self.sent_at
            present[r:r + ny, c:c + nx] = self.present
        self.box = (lo_x, lo_y, hi_x - lo_x, hi_y - lo_y)
        self.cells, self.sent_at, self.present = cells, sent_at, present

    def put(self, txs: np.ndarray, tys: np.ndarray, values: np.ndarray, map_time: int) -> None:
        """Tiles (tx[i], ty[i]) := values[i] (n, tile_cells, tile_cells), sent at `map_time`;
        no tile may come twice in one call."""
        if not len(txs):
            return
        self._cover(txs, tys)
        x0, y0, nx, ny = self.box
        tc = self.tile_cells
        iy, ix = tys - y0, txs - x0
        self.cells.reshape(ny, tc, nx, tc)[iy, :, ix, :] = values
        self.sent_at[iy, ix] = map_time
        self.present[iy, ix] = True

    def dense(self, map_time: int) -> tuple[np.ndarray, tuple[float, float]]:
        """[iy, ix] array over the box of the tiles and its lower-left corner [m], at map
        time `map_time` (the latest snapshot's); the array is the canvas itself unless the
        layer evaporates."""
        x0, y0, nx, ny = self.box
        corner = (x0 * self.tile_cells * self.cell_size, y0 * self.tile_cells * self.cell_size)
        if self.keep == 1.0 or not nx:
            return self.cells, corner
        lag = np.where(self.present, np.maximum(map_time - self.sent_at, 0), 0)
        if not lag.any():
            return self.cells, corner
        # as TileMap: a float32 tile times float32(keep ** lag), the power in float64
        factor = (self.keep ** lag.astype(np.float64)).astype(self.dtype)
        tc = self.tile_cells
        out = self.cells.reshape(ny, tc, nx, tc) * factor[:, None, :, None]
        return out.reshape(ny * tc, nx * tc), corner
