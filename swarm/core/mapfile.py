"""map_server files (nav2_map_server's map_io): a YAML header beside a grey image.

An occupancy grid here is int8 [row, col] with row 0 at the bottom (the ROS
`nav_msgs/OccupancyGrid` order): -1 unknown, 0..100 the occupancy percent. The image is
the same grid with its top row first. Writing follows map_saver's trinary mode (0
occupied, 254 free, 205 unknown); reading follows map_server's three modes (trinary,
scale, raw), `negate` and the two thresholds. Pure: the file I/O is in
`swarm/runlog/mapfiles.py`.

YAML fields: `image` (a path, relative to the YAML's folder), `resolution` [m/cell],
`origin` [x, y, yaw] of the lower-left pixel's corner in the map frame, `negate` (0 or 1),
`occupied_thresh`, `free_thresh` (0 <= free < occupied <= 1) and `mode` (default trinary).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from swarm.core.world import WorldError
from swarm.core.world import _number as world_number

__all__ = [
    "FREE_PIXEL",
    "MODES",
    "MapFileError",
    "MapMeta",
    "OCCUPIED_PIXEL",
    "UNKNOWN_PIXEL",
    "decode_pgm",
    "encode_pgm",
    "grid_from_shades",
    "grid_of_logodds",
    "meta_text",
    "parse_meta",
    "shades_of",
    "trinary_pixels",
]

FREE_PIXEL = 254
OCCUPIED_PIXEL = 0
UNKNOWN_PIXEL = 205
MODES = ("trinary", "scale", "raw")
# map_saver's occupied threshold; for the free one ROS 1's 0.196, not nav2's 0.25: read with
# 0.25, a 205 pixel (occupancy 1 - 205/255 = 0.196) comes back free instead of unknown
SAVE_OCCUPIED_THRESH = 0.65
SAVE_FREE_THRESH = 0.196


class MapFileError(WorldError):
    """A map file is unusable; the message names the file, the field and the reason (as a
    world file's `WorldError`, of which a map file is the other source)."""


def _number(path: str, field: str, v: object) -> float:
    """A finite number (bool is not one), as world files' fields are checked."""
    try:
        return world_number(path, field, v)
    except WorldError as exc:
        raise MapFileError(path, field, exc.reason) from None


@dataclass(frozen=True)
class MapMeta:
    """A map YAML's fields, checked."""

    image: str
    resolution: float  # [m/cell]
    origin: tuple[float, float, float]  # x [m], y [m], yaw [rad] of the lower-left corner
    negate: bool = False
    occupied_thresh: float = SAVE_OCCUPIED_THRESH
    free_thresh: float = SAVE_FREE_THRESH
    mode: str = "trinary"


def parse_meta(doc: object, path: str = "<map.yaml>") -> MapMeta:
    """Check a loaded map YAML (a mapping); fields map_server does not read are ignored."""
    if not isinstance(doc, dict):
        raise MapFileError(path, "(file)", f"expected a YAML mapping, got {type(doc).__name__}")
    for key in ("image", "resolution", "origin", "occupied_thresh", "free_thresh"):
        if key not in doc:
            raise MapFileError(path, key, "missing field")
    image = doc["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapFileError(path, "image", f"expected a file name, got {image!r}")
    res = _number(path, "resolution", doc["resolution"])
    if res <= 0:
        raise MapFileError(path, "resolution", f"must be > 0 m/cell, got {res}")
    origin = doc["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapFileError(path, "origin", f"expected [x, y, yaw], got {origin!r}")
    ox, oy, oyaw = (_number(path, f"origin[{i}]", v) for i, v in enumerate(origin))
    occ = _number(path, "occupied_thresh", doc["occupied_thresh"])
    free = _number(path, "free_thresh", doc["free_thresh"])
    if not 0.0 <= occ <= 1.0:
        raise MapFileError(path, "occupied_thresh", f"must be in [0, 1], got {occ}")
    if not 0.0 <= free <= 1.0:
        raise MapFileError(path, "free_thresh", f"must be in [0, 1], got {free}")
    if free >= occ:
        raise MapFileError(path, "free_thresh", f"must be below occupied_thresh ({occ}), "
                           f"got {free}")
    negate = doc.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):  # True == 1, False == 0
        raise MapFileError(path, "negate", f"expected 0 or 1, got {negate!r}")
    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise MapFileError(path, "mode", f"expected one of {', '.join(MODES)}, got {mode!r}")
    return MapMeta(image.strip(), res, (ox, oy, oyaw), bool(negate), occ, free, mode.lower())


def meta_text(meta: MapMeta, comments: tuple[str, ...] = ()) -> str:
    """The YAML map_saver writes for `meta` (its key order), after `# comment` lines."""
    def num(v: float) -> str:
        return repr(round(float(v), 9) + 0.0)  # + 0.0: no "-0.0"

    lines = [f"# {c}" for c in comments]
    lines += [f"image: {meta.image}", f"mode: {meta.mode}", f"resolution: {num(meta.resolution)}",
              f"origin: [{', '.join(num(v) for v in meta.origin)}]",
              f"negate: {int(meta.negate)}", f"occupied_thresh: {num(meta.occupied_thresh)}",
              f"free_thresh: {num(meta.free_thresh)}"]
    return "\n".join(lines) + "\n"


# --- grid <-> pixels ------------------------------------------------------------------


def grid_of_logodds(logodds: np.ndarray) -> np.ndarray:
    """A robot's occupancy as an occupancy grid the way its figures read it (map accuracy,
    mapped area): log-odds > 0 occupied (100), < 0 free (0), 0 unknown (-1). Its percentages
    thresholded instead would leave a cell seen free fewer than four times unknown."""
    lo = np.asarray(logodds)
    return np.where(lo > 0, 100, np.where(lo < 0, 0, -1)).astype(np.int8)


def trinary_pixels(grid: np.ndarray, free_thresh: float = SAVE_FREE_THRESH,
                   occupied_thresh: float = SAVE_OCCUPIED_THRESH) -> np.ndarray:
    """map_saver's trinary image of an occupancy grid: uint8, top row first; a cell at or
    below free_thresh (in percent, rounded) is 254, at or above occupied_thresh 0, any
    other (unknown, or between) 205."""
    g = np.asarray(grid)
    if g.ndim != 2:
        raise ValueError(f"an occupancy grid is 2-D, got shape {g.shape}")
    g = g.astype(np.int16)
    free_i, occ_i = round(free_thresh * 100.0), round(occupied_thresh * 100.0)
    known = (g >= 0) & (g <= 100)
    out = np.full(g.shape, UNKNOWN_PIXEL, dtype=np.uint8)
    out[known & (g <= free_i)] = FREE_PIXEL
    out[known & (g >= occ_i)] = OCCUPIED_PIXEL
    return np.ascontiguousarray(out[::-1])


def grid_from_shades(shade: np.ndarray, meta: MapMeta,
                     alpha: np.ndarray | None = None) -> np.ndarray:
    """The occupancy grid map_server reads from an image, top row first.

    shade: (h, w) brightness in [0, 1] (the mean of the colour channels and, in trinary
    mode, of the opacity too); alpha: opacity in [0, 1] or None (opaque), used by the
    scale mode, where a pixel not fully opaque is unknown.
    """
    s = np.asarray(shade, dtype=np.float64)
    occ = s if meta.negate else 1.0 - s
    out = np.full(s.shape, -1, dtype=np.int8)
    if meta.mode == "raw":
        v = np.rint(s * 255.0)
        ok = (v >= 0) & (v <= 100)
        out[ok] = v[ok].astype(np.int8)
    else:
        occupied = occ > meta.occupied_thresh
        free = occ < meta.free_thresh
        out[occupied] = 100
        out[free] = 0
        if meta.mode == "scale":
            mid = ~occupied & ~free
            span = meta.occupied_thresh - meta.free_thresh
            out[mid] = np.rint((occ[mid] - meta.free_thresh) / span * 100.0).astype(np.int8)
            if alpha is not None:
                out[np.asarray(alpha) < 1.0] = -1
    return np.ascontiguousarray(out[::-1])


# --- PGM ------------------------------------------------------------------------------


_PGM_TOKEN = re.compile(rb"(?:\s|#[^\n\r]*[\n\r])*(\S+)")


def encode_pgm(pixels: np.ndarray) -> bytes:
    """A binary (P5) 8-bit PGM of a uint8 image, top row first."""
    p = np.ascontiguousarray(pixels, dtype=np.uint8)
    if p.ndim != 2:
        raise ValueError(f"a PGM image is 2-D, got shape {p.shape}")
    h, w = p.shape
    return f"P5\n{w} {h}\n255\n".encode("ascii") + p.tobytes()


def decode_pgm(blob: bytes, path: str = "<image>") -> np.ndarray:
    """Brightness in [0, 1] of a PGM (P5 binary, 8 or 16 bits, or P2 text), top row first."""
    if blob[:2] not in (b"P5", b"P2"):
        raise MapFileError(path, "image", "not a PGM file (no P5 or P2 magic number)")
    pos = 2
    fields = []
    for name in ("width", "height", "maxval"):
        m = _PGM_TOKEN.match(blob, pos)
        if m is None or not m.group(1).isdigit():
            raise MapFileError(path, "image", f"the PGM header has no valid {name}")
        fields.append(int(m.group(1)))
        pos = m.end()
    w, h, maxval = fields
    if w <= 0 or h <= 0:
        raise MapFileError(path, "image", f"the PGM is {w} x {h} pixels: empty")
    if not 0 < maxval < 65536:
        raise MapFileError(path, "image", f"PGM maxval must be 1..65535, got {maxval}")
    n = w * h
    if blob[:2] == b"P5":
        body = blob[pos + 1:]  # one whitespace byte ends the header
        size = 1 if maxval < 256 else 2
        if len(body) < n * size:
            raise MapFileError(path, "image", f"the PGM header says {w} x {h} pixels but "
                               f"the file holds {len(body) // size}")
        vals = np.frombuffer(body, dtype=np.uint8 if size == 1 else ">u2", count=n)
    else:
        tokens = blob[pos:].split()
        if len(tokens) < n:
            raise MapFileError(path, "image", f"the PGM header says {w} x {h} pixels but "
                               f"the file holds {len(tokens)}")
        try:
            vals = np.array([int(t) for t in tokens[:n]], dtype=np.int64)
        except ValueError:
            raise MapFileError(path, "image", "a P2 PGM pixel is not an integer") from None
    if int(vals.max()) > maxval:
        raise MapFileError(path, "image", f"a pixel exceeds the PGM's maxval {maxval}")
    return vals.reshape(h, w).astype(np.float64) / maxval


def shades_of(channels: np.ndarray, mode: str, max_value: float = 255.0
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """(shade, alpha) of a decoded image (h, w) grey or (h, w, c) with c = 2 (grey and
    alpha), 3 (RGB) or 4 (RGBA), as map_server averages them: in trinary mode the opacity
    is averaged in with the colours."""
    a = np.asarray(channels, dtype=np.float64) / max_value
    if a.ndim == 2:
        return a, None
    c = a.shape[2]
    colour = a[..., :1].repeat(3, axis=2) if c in (1, 2) else a[..., :3]
    alpha = a[..., -1] if c in (2, 4) else None
    if alpha is not None and mode == "trinary":
        return np.concatenate([colour, alpha[..., None]], axis=2).mean(axis=2), alpha
    return colour.mean(axis=2), alpha

