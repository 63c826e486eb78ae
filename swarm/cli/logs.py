"""Looking at a run: `swarm inspect`, `swarm replay` and `swarm log recover|views`."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from swarm.cli.common import SwarmError, cli, int_list
from swarm.cli.ros2_options import run_ros2_options
from swarm.cli.view_options import EVERY_HELP, check_view_every


class BrokenLog(SwarmError):
    """A log that is not a complete MCAP file (exit code 2); the message says how to recover."""


def _run_log(path: Path):
    from swarm.runlog.reader import BrokenLogError, open_run

    try:
        return open_run(path)
    except BrokenLogError as exc:
        raise BrokenLog(str(exc)) from None
    except FileNotFoundError as exc:
        raise SwarmError(str(exc)) from None


def _reading(what):
    """Run `what()`, turning a log that breaks while being read into BrokenLog."""
    from swarm.runlog.reader import BrokenLogError

    try:
        return what()
    except BrokenLogError as exc:
        raise BrokenLog(str(exc)) from None


@cli.command()
@click.argument("run", type=click.Path(exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="The whole report as JSON (the summary's "
              "figures at the top level, file details under `log`).")
def inspect(run, as_json) -> None:
    """What a logged run was: settings, world, topics, events and figures (RUN.mcap or RUNDIR)."""
    from swarm.runlog.inspection import inspect_log, report_json, report_text

    report = _reading(lambda: inspect_log(_run_log(run)))
    click.echo(report_json(report) if as_json else report_text(report))


@cli.command()
@click.argument("run", type=click.Path(exists=True, path_type=Path))
@click.option("--render", "render_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Write PNGs of the world and of each robot's maps, and run.gif.")
@click.option("--at", "at", multiple=True, metavar="TICK[,TICK...]",
              help="Ticks to draw (repeatable) [the last tick].")
@click.option("--every", type=click.IntRange(1), default=None,
              help="Also draw every N-th tick; the GIF's frame step [log_every].")
@click.option("--robots", "robots", default=None, metavar="K,...",
              help="Robots whose maps to draw [all].")
@click.option("--no-gif", is_flag=True, help="Skip run.gif.")
@click.option("--republish", is_flag=True, help="Publish the recorded wire messages over Zenoh.")
@click.option("--serve", default=None, metavar="[HOST:]PORT",
              help="Play the log to Foxglove over the Foxglove WebSocket protocol, as "
                   "`swarm run --live` serves a run (host 127.0.0.1 unless given; port 0: a "
                   "free one); it starts when a client subscribes.")
@click.option("--speed", type=click.FloatRange(0), default=1.0, show_default=True,
              help="Times the recorded pace, for --republish and --serve (0: as fast as "
                   "possible).")
@click.option("--connect", default=None, help="Router endpoint [start a router].")
@click.option("--listen", default=None, help="Endpoint of the router started when no "
              "--connect is given [a free port].")
@click.option("--run-id", default=None, help="Run id to republish under [<old id>-replay-<hex>].")
@click.option("--wait-recorder", type=click.FloatRange(0), default=None, metavar="SECONDS",
              help="Wait up to this long for a recorder of the new run before publishing.")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None)
@click.option("--check-agent", "check", type=click.IntRange(0), default=None, metavar="K",
              help="Run robot K's agent code on its recorded inputs; exit 1 on divergence.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@run_ros2_options
@click.option("--export-maps", "maps_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Write each robot's final map and the world's true map as "
                                 "map_server files (robot_k.yaml + .pgm, truth.yaml + .pgm).")
def replay(run, render_dir, at, every, robots, no_gif, republish, serve, speed, connect, listen,
           run_id, wait_recorder, zenoh_config, check, quiet, ros2, maps_dir) -> None:
    """Replay a logged run: draw it (--render), publish it again (--republish), play it to
    Foxglove (--serve) or re-run a robot's agent on its inputs and compare its outputs bit
    for bit (--check-agent K)."""
    republish = republish or ros2 is not None  # --ros2: republished, a bridge beside it
    modes = [m for m, on in (("--render", render_dir is not None), ("--republish", republish),
                             ("--serve", serve is not None),
                             ("--check-agent", check is not None),
                             ("--export-maps", maps_dir is not None)) if on]
    if len(modes) != 1:
        raise SwarmError("give exactly one of --render DIR, --republish, --serve [HOST:]PORT, "
                         "--check-agent K, --export-maps DIR"
                         + (f" (got {', '.join(modes)})" if modes else ""))
    log = _run_log(run)
    if maps_dir is not None:
        from swarm.runlog.mapfiles import export_maps

        rep = _reading(lambda: export_maps(log, maps_dir))
        click.echo(f"wrote {len(rep.written)} maps to {maps_dir}" + (
            f"; robots {rep.no_map} logged no map" if rep.no_map else ""))
        return
    if serve is not None:
        from swarm.runtime.live import LiveError, check_exposure, parse_address, serve_log

        try:
            address = parse_address(serve, "--serve")
            warning = check_exposure(address, tls=False, insecure=True, flag="--serve")
            if warning:
                click.echo(f"warning: {warning}", err=True)
            rep = _reading(lambda: serve_log(log, address, speed=speed,
                                             announce=lambda text: click.echo(text, err=True)))
        except (LiveError, ValueError) as exc:
            raise SwarmError(str(exc)) from None
        click.echo(f"played {rep.messages} messages to {rep.url} in {rep.wall_s:.1f} s"
                   + (" (interrupted)" if rep.stopped else ""))
        sys.exit(130 if rep.stopped else 0)
    if render_dir is not None:
        from swarm.runlog.frames import render_replay

        ticks = [t for spec in at for t in (int_list("--at", spec) or [])]
        try:
            rep = _reading(lambda: render_replay(log, render_dir, at=ticks, every=every,
                                                 robots=int_list("--robots", robots),
                                                 gif=not no_gif, progress=not quiet))
        except ValueError as exc:
            raise SwarmError(str(exc)) from None
        click.echo(f"wrote {len(rep.pngs)} PNGs" + (f" and {rep.gif} ({rep.gif_frames} frames)"
                                                    if rep.gif else "") + f" to {render_dir}")
    elif republish:
        import secrets

        from swarm.core.keys import check_run_id
        from swarm.ros2.replay import replay_to_ros2
        from swarm.runtime.republish import republish_run
        from swarm.runtime.transport.config import TransportError

        base = str(log.metadata().get("run_id") or "run")[:40]
        rid = run_id or f"{base}-replay-{secrets.token_hex(3)}"
        try:
            check_run_id(rid)
            rep = _reading(lambda: republish_run(
                log, rid, connect=connect, listen=listen, zenoh_config=zenoh_config,
                speed=speed, wait_recorder=wait_recorder, progress=not quiet,
                announce=lambda text: click.echo(text)) if ros2 is None else replay_to_ros2(
                log, rid, ros2, connect=connect, listen=listen, zenoh_config=zenoh_config,
                speed=speed, progress=not quiet, announce=lambda text: click.echo(text)))
        except (ValueError, TransportError, TimeoutError, RuntimeError) as exc:
            raise SwarmError(str(exc)) from None
        click.echo(f"published {rep.messages} messages as run {rep.run_id} in {rep.wall_s:.1f} s"
                   + (" (interrupted)" if rep.stopped else ""))
        sys.exit(130 if rep.stopped else 0)
    else:
        from swarm.runlog.replay import ReplayError, check_agent

        try:
            result = _reading(lambda: check_agent(log, check))
        except ReplayError as exc:
            raise SwarmError(f"cannot check robot {check}: {exc}") from None
        click.echo(result.describe())
        sys.exit(0 if result.ok else 1)


@cli.group("log")
def log_group() -> None:
    """Repair MCAP logs, or add the Foxglove topics to a wire-only one."""


@log_group.command("recover")
@click.argument("broken", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Where to write the repaired file.")
def log_recover(broken, output) -> None:
    """Keep every complete message of a file whose writer was killed."""
    from swarm.runlog.inspection import recover_log

    try:
        click.echo(recover_log(broken, output))
    except ValueError as exc:
        raise SwarmError(str(exc)) from None


@log_group.command("views")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Where to write the copy with the Foxglove topics.")
@click.option("--views", type=click.Choice(["light", "full"]), default="light",
              show_default=True, help="The views to add, as `swarm run --views` writes them.")
@click.option("--view-every", type=click.IntRange(1), default=None, metavar="TICKS",
              help=EVERY_HELP)
def log_views(source, output, views, view_every) -> None:
    """Copy a run logged with --views none (RUN.mcap or its directory), adding the Foxglove
    topics (/tf, grids, scans, /scene, /log) from its wire channels, as the recorder writes
    them live. Experiment trials are logged that way: open one in Foxglove after this."""
    from swarm.runlog.recording import derive_views
    from swarm.runlog.view_modes import ViewOptions

    run = _run_log(source)  # a clear error for a broken or missing log
    if output.exists():
        raise SwarmError(f"--output: {output} exists; choose another path or remove it")
    if view_every is not None and "run" in run.metadata_names():
        check_view_every(view_every, int(run.metadata().get("log_every", 1)))
    try:
        n = _reading(lambda: derive_views(source, output, ViewOptions(views, view_every)))
    except ValueError as exc:
        raise SwarmError(str(exc)) from None
    click.echo(f"{output}: {n} wire messages with their {views} Foxglove topics")
