"""The commands each process of a run is: `swarm router`, `world`, `agent` and `record`."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click

from swarm.cli import ros2_robot as ros2_commands
from swarm.cli.common import (
    SwarmError,
    cli,
    live_address,
    live_options,
    merged_settings,
    process_options,
    process_zenoh_conf,
    settings_file,
    world_check,
)
from swarm.cli.view_options import check_view_every, views_options
from swarm.core.settings import MAX_ROBOTS


@cli.command()
@click.option("--listen", default="tcp/127.0.0.1:7447", show_default=True,
              help="Endpoint to listen on.")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None)
@click.option("--ready-file", type=click.Path(dir_okay=False), default=None,
              help="Write the listening endpoints here once open.")
def router(listen, zenoh_config, ready_file) -> None:
    """A Zenoh router (no zenohd needed): the rendezvous point of a run."""
    from swarm.runtime.router import run_router
    from swarm.runtime.transport.config import TransportError

    try:
        run_router([listen], config_file=zenoh_config, ready_file=ready_file)
    except TransportError as exc:
        raise SwarmError(str(exc)) from None


@cli.command()
@process_options
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False),
              default=None, help="Settings as JSON (as written by `swarm run`).")
@click.option("--world", default=None, help="World name or TOML path.")
@click.option("--robots", type=click.IntRange(1, MAX_ROBOTS), default=None)
@click.option("--iterations", type=click.IntRange(1), default=None)
@click.option("--seed", type=click.IntRange(0), default=None)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE")
@click.option("--checkpoint-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Write world checkpoints here and resume from them after a restart.")
@click.option("--join-timeout", type=float, default=60.0, show_default=True,
              help="Seconds to wait for every robot to join.")
@click.option("--wait-recorder", type=click.FloatRange(0), default=0.0, show_default=True,
              help="Seconds to wait for the run's recorder before tick 0, so that the log "
                   "has every tick (0: start without waiting; `swarm run` waits).")
@click.option("--fault-plan", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Planned faults (JSON, as `swarm run` "
                                 "writes it): the clock holds each tick until its fault has "
                                 "taken effect.")
@ros2_commands.sim_options
def world(mode, connect, run_id, zenoh_config, config_file, world, robots, iterations, seed,
          overrides, checkpoint_dir, join_timeout, wait_recorder, fault_plan, ros2_sim) -> None:
    """The world server: pymunk physics, sensing and the lock-step clock."""
    serve = ros2_commands.serve(ros2_sim)
    s = merged_settings(settings_file(config_file), overrides, world=world, robots=robots, iterations=iterations, seed=seed)
    w = world_check(s.world)
    ckpt = None
    if checkpoint_dir:
        checkpoint_dir.mkdir(parents=True, exist_ok=True)
        ckpt = checkpoint_dir / f"{run_id}-world.ckpt"
    plan = read_fault_plan(fault_plan, s.robots) if fault_plan else None
    sys.exit(serve(process_zenoh_conf(mode, connect, zenoh_config), s, w, run_id, checkpoint=ckpt,
                   join_timeout=join_timeout, wait_recorder=wait_recorder, fault_plan=plan))


def read_fault_plan(path: Path, robots: int) -> list[dict]:
    """`--fault-plan FILE`: [{action, robot, tick, order}, ...] (robot -1: the router, -2
    the recorder, -3 the world); a bad entry is refused with its index and field."""
    try:
        plan = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SwarmError(f"--fault-plan {path}: not readable JSON ({exc})") from None
    if not isinstance(plan, list):
        raise SwarmError(f"--fault-plan {path}: expected a list of faults")
    for i, f in enumerate(plan):
        where = f"--fault-plan {path}: fault {i}"
        if not isinstance(f, dict) or set(f) != {"action", "robot", "tick", "order"}:
            raise SwarmError(f"{where}: expected the fields action, robot, tick, order")
        if f["action"] not in ("kill", "restart", "freeze", "thaw"):
            raise SwarmError(f"{where}: action {f['action']!r} is not kill, restart, freeze "
                             "or thaw")
        for name, low, top in (("robot", -3, robots - 1), ("tick", 0, 1 << 40),
                               ("order", 0, 1 << 40)):
            v = f[name]
            if type(v) is not int or not low <= v <= top:
                raise SwarmError(f"{where}: {name} {v!r} is not an integer in {low}..{top}")
    return plan


@cli.command()
@process_options
@click.option("--id", "robot", type=click.IntRange(0), default=None, help="Robot id K.")
@click.option("--checkpoint-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Write checkpoints here; a restarted agent resumes from its latest.")
@click.option("--join-timeout", type=float, default=60.0, show_default=True)
@ros2_commands.robot_options
def agent(mode, connect, run_id, zenoh_config, robot, checkpoint_dir, join_timeout) -> None:
    """One robot agent: its own maps, IAS-SS steering, shares with robots in range."""
    # numpy.random imports `secrets`, so hashlib, whose OpenSSL backend maps libcrypto
    # into an agent that hashes nothing; without it hashlib uses CPython's own code.
    sys.modules.setdefault("_hashlib", None)  # type: ignore[arg-type]  # typeshed omits None, which blocks the import
    from robot_agent.agent import run_agent
    from robot_agent.join import JoinError

    if checkpoint_dir:
        checkpoint_dir.mkdir(parents=True, exist_ok=True)
    try:
        sys.exit(run_agent(process_zenoh_conf(mode, connect, zenoh_config), robot, run_id,
                           checkpoint_dir=checkpoint_dir, join_timeout=join_timeout))
    except JoinError as exc:
        raise click.ClickException(str(exc)) from None


@cli.command()
@process_options
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="MCAP file or directory (a restarted recorder writes run.1.mcap, ...).")
@click.option("--ready-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write this file once the recorder listens.")
@click.option("--nice", "niceness", type=click.IntRange(0, 19), default=0, show_default=True,
              help="Lower the recorder's CPU priority by this much (`swarm run` uses 10): on "
                   "a machine it shares with the robots it then takes the idle time and "
                   "catches up from its queue, instead of slowing the clock.")
@views_options("light")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False),
              default=None, help="The run's settings (JSON, as `swarm run` writes them) "
                                 "when no world server serves them: a run of ROS 2 robots "
                                 "(docs/ros2.md); the log then has no ground truth.")
@click.option("--restart-patience", type=click.FloatRange(0), default=60.0, show_default=True,
              metavar="SECONDS", help="With --config: how long to wait, once no agent is "
              "left, for a robot that stopped before its last tick (a killed agent that its "
              "supervisor restarts from its checkpoint) before the recording ends.")
@live_options
def record(mode, connect, run_id, zenoh_config, out, ready_file, niceness, views, view_every,
           config_file, restart_patience, live, live_insecure) -> None:
    """The recorder: every message of the run into one MCAP file."""
    from click.core import ParameterSource

    from swarm.runlog.view_modes import view_options
    from swarm.runtime.live import LiveError
    from swarm.runtime.recorder import record as rec
    from swarm.runtime.transport.config import uses_tls

    given = click.get_current_context().get_parameter_source("restart_patience")
    if config_file is None and given is ParameterSource.COMMANDLINE:
        raise SwarmError("--restart-patience: only a recorder given --config waits for a "
                         "robot that stopped short (a run of ROS 2 robots); with a world "
                         "server the world's clock does")
    settings = settings_file(config_file) if config_file else None
    if settings is not None:
        check_view_every(view_every, settings.log_every)
    conf = process_zenoh_conf(mode, connect, zenoh_config)
    address = live_address(live, live_insecure, tls=uses_tls(conf))
    if niceness:
        os.nice(niceness)  # before Zenoh starts its threads, which inherit it
    try:
        code = rec(conf, run_id, out, ready_file=ready_file,
                   views=view_options(views, view_every), live=address,
                   announce=lambda text: click.echo(text, err=True),
                   settings=settings, restart_patience=restart_patience)
    except LiveError as exc:
        raise SwarmError(f"--live: {exc}") from None
    sys.exit(code)
