"""map_server files on disk: a run's maps written as YAML + PGM pairs, and a pair read back.

`export_maps` writes each robot's final occupancy grid (`robot_k.yaml` + `robot_k.pgm`, in
its own map frame `robot_k/map`) and the world's true map (`truth.yaml` + `truth.pgm`, in
the world frame) as map_saver writes them (`swarm/core/mapfile.py`). `read_map` reads a
pair as map_server does: the YAML, then its image (PGM P5 or P2 by our own reader, PNG and
the other formats pillow opens).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from swarm.core.map_import import world_from_grid
from swarm.core.mapfile import (
    MapFileError,
    MapMeta,
    decode_pgm,
    encode_pgm,
    grid_from_shades,
    grid_of_logodds,
    meta_text,
    parse_meta,
    shades_of,
    trinary_pixels,
)
from swarm.core.world import World, rasterise
from swarm.runlog.reader import RunLog
from swarm.runlog.summary import load

__all__ = ["Export", "export_maps", "map_world", "read_map", "write_map"]


def write_map(folder: Path, stem: str, grid: np.ndarray, resolution: float,
              origin: tuple[float, float, float], comments: tuple[str, ...] = ()) -> Path:
    """Write `stem.yaml` and `stem.pgm` (trinary) of an occupancy grid [row, col], row 0
    at the bottom; returns the YAML's path."""
    folder.mkdir(parents=True, exist_ok=True)
    meta = MapMeta(image=f"{stem}.pgm", resolution=resolution, origin=origin)
    pixels = trinary_pixels(grid, meta.free_thresh, meta.occupied_thresh)
    (folder / meta.image).write_bytes(encode_pgm(pixels))
    path = folder / f"{stem}.yaml"
    path.write_text(meta_text(meta, comments), encoding="utf-8")
    return path


def _image_shades(blob: bytes, meta: MapMeta, where: str
                  ) -> tuple[np.ndarray, np.ndarray | None]:
    if blob[:2] in (b"P5", b"P2"):
        return decode_pgm(blob, where), None
    from PIL import Image, UnidentifiedImageError

    try:
        opened = Image.open(io.BytesIO(blob))
        opened.load()
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise MapFileError(where, "image", f"not an image pillow can read: {exc}") from None
    img: Image.Image = opened
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        return shades_of(np.asarray(img), meta.mode, 65535.0)
    if img.mode not in ("L", "LA", "RGB", "RGBA"):
        img = img.convert("RGBA" if "transparency" in img.info or "A" in img.mode else "RGB")
    return shades_of(np.asarray(img), meta.mode, 255.0)


def read_map(path: str | Path) -> tuple[MapMeta, np.ndarray]:
    """(fields, occupancy grid [row, col], row 0 at the bottom) of a map YAML and its
    image; a bad file raises `MapFileError` naming the file and the field."""
    p = Path(path)
    where = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MapFileError(where, "(file)", f"cannot read the file: {exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MapFileError(where, "(syntax)", f"not valid YAML: {exc}") from None
    meta = parse_meta(doc, where)
    image = Path(meta.image) if Path(meta.image).is_absolute() else p.parent / meta.image
    try:
        blob = image.read_bytes()
    except OSError as exc:
        raise MapFileError(where, "image", f"cannot read {image}: {exc.strerror or exc}") \
            from None
    shade, alpha = _image_shades(blob, meta, f"{where} (image {image.name})")
    return meta, grid_from_shades(shade, meta, alpha)


def map_world(path: str | Path, *, sectors: tuple[int, int] | None = None,
              start: tuple[float, float, float, float] | None = None,
              tolerance: float | None = None, name: str | None = None) -> tuple[str, World]:
    """(world file text, world) of a map_server map (`swarm/core/map_import.py`); a bad
    map raises `MapFileError`, an option that does not fit it `map_import.ImportError_`."""
    p = Path(path)
    meta, grid = read_map(p)
    note = (f"Imported from {p.name} by `swarm worlds import`; the world's origin is the "
            f"image's lower-left corner,\nwhich is ({meta.origin[0]:g}, {meta.origin[1]:g}) m "
            f"in the map's frame (yaw {meta.origin[2]:g} rad).")
    return world_from_grid(grid, meta.resolution, name or p.stem, sectors=sectors, start=start,
                           tolerance=tolerance, note=note)


@dataclass
class Export:
    """What `export_maps` wrote: the YAML files, and the robots that had no map."""

    written: list[Path] = field(default_factory=list)
    no_map: list[int] = field(default_factory=list)


def export_maps(log: RunLog, folder: Path) -> Export:
    """Write the world's true map and each robot's final occupancy grid as map_server pairs."""
    data = load(log, curves=False, field_figures=False)
    s, world = data.settings, data.world
    out = Export()
    truth = rasterise(world, s.cell_size)
    out.written.append(write_map(
        folder, "truth", np.where(truth.occupied, 100, 0).astype(np.int8), s.cell_size,
        (0.0, 0.0, 0.0),
        (f"the true map of world '{world.name}' in the world frame: origin at its lower-left "
         "corner; walls occupied, the rest free",)))
    for k in range(s.robots):
        tm, start = data.maps.get(k), data.starts.get(k)
        if tm is None or start is None or not tm.tiles["occupancy"]:
            out.no_map.append(k)
            continue
        logodds, (x0, y0) = tm.dense("occupancy")
        out.written.append(write_map(
            folder, f"robot_{k}", grid_of_logodds(logodds), s.cell_size, (x0, y0, 0.0),
            (f"robot {k}'s final occupancy grid in its own map frame robot_{k}/map, whose "
             "origin is the robot's start pose;",
             f"that start is (x, y, theta) = ({start.x:.6g}, {start.y:.6g}, "
             f"{start.theta:.6g}) in the world frame of truth.yaml")))
    return out
