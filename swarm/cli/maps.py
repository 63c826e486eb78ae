"""`swarm worlds import`: a world file from a map_server map (docs/maps.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from swarm.cli.common import SwarmError, checked_map_world
from swarm.cli.run import worlds

if TYPE_CHECKING:
    pass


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
    if output.exists() and not force:
        raise SwarmError(f"--output: {output} exists; choose another path or pass --force")
    text, world = checked_map_world(map_yaml, sectors=_pair("--sectors", sectors, "x", 2, int),
                                    start=_pair("--start", start, ",", 4), tolerance=tolerance,
                                    name=name)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(text, encoding="utf-8")
    click.echo(f"wrote {output}: {world.width:g} x {world.height:g} m, {len(world.walls)} walls, "
               f"sectors {world.sectors[0]} x {world.sectors[1]}, start {list(world.start)}")
