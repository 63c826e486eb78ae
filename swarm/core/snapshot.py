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


def decode_tiles(blob: bytes, tile_cells: int, cap: int) -> list[Tile]:
    """Inverse of `encode_tiles`; checks every tile, and each layer's values in one pass."""
    sizes = {name: tile_cells * tile_cells * dt.itemsize for name, dt in LAYER_DTYPES.items()}
    body = decode_tile_list(blob, cap, sizes)
    out: list[Tile | None] = [None] * len(body)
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
        for n, i in enumerate(idx):
            out[i] = Tile(layer, body[i][1], body[i][2], vals[n])
    return cast("list[Tile]", out)  # every index was filled: each item has a layer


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
