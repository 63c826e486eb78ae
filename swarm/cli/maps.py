"""`swarm worlds import`: a world file from a map_server map (docs/maps.md)."""

from __future__ import annotations

from pathlib import Path

import click

from swarm.cli.common import SwarmError
from swarm.cli.run import worlds


def _pair(flag: str, text: str | None, sep: str, n: int, kind=float) -> tuple | None:
    if text is None:
        return None
    try:
        values = tuple(kind(v) for v in text.replace(" ", "").split(sep))
    except ValueError:
        values = ()
    if len(values) != n:
        shape = sep.join(["N"] * n)
        raise SwarmError(f"{flag}: expected {shape}, got {text!r}")
    return values


@worlds.command("import")
@click.argument("map_yaml", metavar="MAP.yaml", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Where to write the world file (TOML).")
@click.option("--sectors", default=None, metavar="COLSxROWS",
              help="The sector grid over the map, e.g. 6x4 [about 5 m sectors].")
@click.option("--start", default=None, metavar="X0,Y0,X1,Y1",
              help="Start region [m] in the world's frame (origin at the image's lower-left "
                   "corner); every cell in it must be free [the largest free square, at most "
                   "5 m].")
@click.option("--tolerance", type=float, default=None, metavar="M",
              help="How far [m] a simplified wall may stray from the cells' outline [half "
                   "a cell].")
@click.option("--name", default=None, help="The world's name [the YAML file's stem].")
@click.option("--force", is_flag=True, help="Overwrite --output if it exists.")
def worlds_import(map_yaml, output, sectors, start, tolerance, name, force) -> None:
    """Turn a map_server map (MAP.yaml and its PGM/PNG image) into a world file: the
    occupied and unknown cells' outlines become walls, the sectors a grid over the map.
    Run it with `swarm run --world world.toml`."""
    from swarm.core.map_import import ImportError_, world_from_grid
    from swarm.core.mapfile import MapFileError
    from swarm.runlog.mapfiles import read_map

    if output.exists() and not force:
        raise SwarmError(f"--output: {output} exists; choose another path or pass --force")
    try:
        meta, grid = read_map(map_yaml)
    except MapFileError as exc:
        raise SwarmError(str(exc)) from None
    cols_rows = _pair("--sectors", sectors, "x", 2, int)
    region = _pair("--start", start, ",", 4)
    note = (f"Imported from {map_yaml.name} by `swarm worlds import`; the world's origin is "
            f"the image's lower-left corner,\nwhich is ({meta.origin[0]:g}, "
            f"{meta.origin[1]:g}) m in the map's frame (yaw {meta.origin[2]:g} rad).")
    try:
        text, world = world_from_grid(grid, meta.resolution, name or map_yaml.stem,
                                      sectors=cols_rows, start=region, tolerance=tolerance,
                                      note=note)
    except ImportError_ as exc:
        flag = {"start": "--start", "sectors": "--sectors", "tolerance": "--tolerance"}
        if exc.field == "start" and region is None:
            raise SwarmError(f"{map_yaml}: no free start region ({exc.reason}); give "
                             "--start X0,Y0,X1,Y1") from None
        if exc.field in flag:
            raise SwarmError(f"{flag[exc.field]}: {exc.reason}") from None
        raise SwarmError(f"{map_yaml}: field '{exc.field}': {exc.reason}") from None
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(text, encoding="utf-8")
    click.echo(f"wrote {output}: {world.width:g} x {world.height:g} m, {len(world.walls)} walls, "
               f"sectors {world.sectors[0]} x {world.sectors[1]}, start {list(world.start)}")
