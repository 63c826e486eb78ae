"""Maps and tile lists that the tile, snapshot and share tests build on."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from swarm.core import snapshot
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.maps import RobotMap, beam_angles
from swarm.core.settings import Settings
from swarm.core.tiles import LAYER_DTYPES, compress

S = Settings()


TC = S.tile_cells


CAP = 16 * 1024 * 1024


def busy_map(steps: int = 6) -> RobotMap:
    """A map with all three layers written, from a few scans along a line."""
    m = RobotMap(S)
    angles = beam_angles(S)
    ranges = np.where(np.arange(angles.size) % 7 == 0, 2.5, S.laser_range)
    for t in range(steps):
        pose = Pose2D(0.4 * t, 0.1 * t, 0.2 * t)
        m.occupancy.update_from_scan(pose, ranges, angles)
        m.trace.mark(pose)
        m.pheromone.deposit(t, pose, ranges, angles)
        m.time = t
    return m


def pack(body) -> bytes:
    return compress(msgpack.packb(body, use_bin_type=True))


def refused(blob, reason: str | None = None, cap: int = CAP) -> MessageError:
    with pytest.raises(MessageError) as exc:
        snapshot.decode_tiles(blob, TC, cap)
    if reason is not None:
        assert exc.value.reason == reason, exc.value
    return exc.value


def tiles_equal(a, b) -> bool:
    if len(a) != len(b):
        return False
    for (la, xa, ya, va), (lb, xb, yb, vb) in zip(a, b, strict=True):
        if (la, xa, ya) != (lb, xb, yb) or va.dtype != vb.dtype:
            return False
        if not np.array_equal(va, vb, equal_nan=True):
            return False
    return True


def good_tile(layer="trace", tx=0, ty=0):
    dt = LAYER_DTYPES[layer]
    return [layer, tx, ty, np.zeros((TC, TC), dtype=dt).tobytes()]
