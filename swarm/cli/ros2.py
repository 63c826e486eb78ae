"""ROS 2 without ROS 2: `swarm ros2 bridge` and `swarm log export RUN --ros2 -o DIR`."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from swarm.cli.common import SwarmError, cli, process_options, process_zenoh_conf
from swarm.cli.logs import _reading, _run_log, log_group
from swarm.cli.ros2_options import ros2_options


@cli.group("ros2")
def ros2_group() -> None:
    """A run as ROS 2 topics over rmw_zenoh (docs/ros2.md)."""


@ros2_group.command("bridge")
@process_options
@click.option("--domain", "--ros2-domain", "domain", type=click.IntRange(0, 232), default=0,
              show_default=True, help="ROS_DOMAIN_ID of the ROS 2 side.")
@ros2_options
@click.option("--linger", type=click.FloatRange(0), default=None, metavar="SECONDS",
              help="Stop this long after the run's end [serve the last maps until "
                   "interrupted].")
@click.option("--ready-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write this file (JSON: domain, topics) once the ROS 2 graph is declared.")
def bridge(mode, connect, run_id, zenoh_config, domain, namespace, truth, distro, linger,
           ready_file) -> None:
    """Publish run RUN_ID's robots as ROS 2 nodes, topics and transforms over rmw_zenoh."""
    from swarm.core.keys import check_run_id
    from swarm.ros2.bridge import bridge as run_bridge
    from swarm.ros2.translate import run_namespace

    try:
        check_run_id(run_id)
        run_namespace(namespace)
    except ValueError as exc:
        raise SwarmError(str(exc)) from None
    sys.exit(run_bridge(process_zenoh_conf(mode, connect, zenoh_config), run_id, domain=domain,
                        distro=distro, truth=truth, prefix=namespace, linger=linger,
                        ready_file=ready_file))


@log_group.command("export")
@click.argument("run", type=click.Path(exists=True, path_type=Path))
@click.option("--ros2", "ros2", is_flag=True, required=True,
              help="As a rosbag2 folder (MCAP storage, CDR, ros2msg schemas): the one "
                   "export there is, named for what it is.")
@click.option("-o", "--out", type=click.Path(path_type=Path), required=True,
              help="The rosbag2 folder to write (must not exist).")
@click.option("--ros2-truth", "truth", is_flag=True,
              help="Also store world -> robot_k/map (the true starts) on /tf_static.")
@click.option("--ros2-namespace", "namespace", default="", metavar="NS",
              help="Put every topic under this ROS 2 namespace [none].")
def log_export(run, ros2, out, truth, namespace) -> None:
    """Export a logged run (RUN.mcap or RUNDIR) for ROS 2 tools: `ros2 bag play DIR`."""
    from swarm.ros2.rosbag import export_rosbag
    from swarm.ros2.translate import run_namespace

    try:
        run_namespace(namespace)
        rep = _reading(lambda: export_rosbag(_run_log(run), out, truth=truth, prefix=namespace))
    except ValueError as exc:
        raise SwarmError(str(exc)) from None
    click.echo(f"wrote {rep.messages} messages on {len(rep.counts)} topics to {rep.path}"
               + (f" (dropped {sum(rep.rejected.values())} malformed wire messages)"
                  if rep.rejected else ""))

