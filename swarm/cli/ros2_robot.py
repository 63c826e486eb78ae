"""The flags of `swarm agent --ros2-robot`, `swarm world --ros2-sim` and `swarm run
--ros2-sim` (the children's arguments are `swarm.runtime.ros2_launch`'s)."""

from __future__ import annotations

import functools
import sys

import click

from swarm.cli import common
from swarm.cli.common import SwarmError, merged_settings, process_zenoh_conf
from swarm.ros2.rmw import DEFAULT_DISTRO, DISTROS
from swarm.runtime.ros2_launch import SIM_MODES


def _common(f):
    f = click.option("--ros2-distro", "ros2_distro", type=click.Choice(DISTROS),
                     default=DEFAULT_DISTRO, show_default=True,
                     help="The ROS 2 distribution of the robots' side.")(f)
    f = click.option("--ros2-domain", "ros2_domain", type=click.IntRange(0, 232), default=0,
                     show_default=True, help="ROS_DOMAIN_ID of the ROS 2 topics.")(f)
    return click.option("--cmd-vel-stamped", is_flag=True,
                        help="cmd_vel as geometry_msgs/TwistStamped (Jazzy's "
                             "diff_drive_controller), not Twist.")(f)


def robot_options(f):
    """`swarm agent --ros2-robot NS ...`: when given, the agent drives that ROS 2 robot
    (robot_agent.ros2_robot) instead of joining a world; `--id` is then optional."""
    @functools.wraps(f)
    def wrapper(*args, ros2_robot, cmd_vel_stamped, ros2_domain, ros2_distro, lockstep,
                settings_file, overrides, max_speed, stop_distance, stale_after, lost_after,
                **kw):
        if ros2_robot is None:
            if kw.get("robot") is None:
                raise SwarmError("--id is required (or --ros2-robot NAMESPACE)")
            return f(*args, **kw)
        from robot_agent.ros2_robot import Limits, robot_id, run_ros2_agent

        s = merged_settings(common.settings_file(settings_file), overrides)
        try:
            k = robot_id(ros2_robot, kw.get("robot"))
            limits = Limits(max_speed, stop_distance, stale_after, lost_after)
            from swarm.ros2.rmw import check_name

            check_name(ros2_robot, "--ros2-robot")
        except ValueError as exc:
            raise SwarmError(str(exc)) from None
        conf = process_zenoh_conf(kw["mode"], kw["connect"], kw["zenoh_config"])
        ckpt = kw.get("checkpoint_dir")
        if ckpt:
            ckpt.mkdir(parents=True, exist_ok=True)
        from swarm.ros2.checkpoint import CheckpointError

        try:
            code = run_ros2_agent(conf, ros2_robot, k, s, kw["run_id"], limits=limits,
                                  stamped=cmd_vel_stamped, lockstep=lockstep,
                                  domain=ros2_domain, distro=ros2_distro, checkpoint_dir=ckpt)
        except CheckpointError as exc:  # a file in --checkpoint-dir it cannot resume from
            raise SwarmError(f"--checkpoint-dir: {exc}") from None
        sys.exit(code)

    w = _common(wrapper)
    for name, default, what in (("--lost-after", 2.0, "Wall seconds without a scan after "
                                 "which the robot is stopped and it is logged."),
                                ("--stale-after", 0.5, "Robot seconds: a scan or odometry "
                                 "older than this stops the robot."),
                                ("--stop-distance", 0.3, "[m] A laser return nearer than this "
                                 "stops forward motion (turning in place stays allowed)."),
                                ("--max-speed", 0.5, "[m/s] Forward speed limit (the run's "
                                 "`speed` setting is the other).")):
        w = click.option(name, type=click.FloatRange(0), default=default, show_default=True,
                         help=what)(w)
    w = click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                     help="A setting for the robot's brain (with --ros2-robot).")(w)
    w = click.option("--config", "settings_file", type=click.Path(exists=True, dir_okay=False),
                     default=None, help="Settings as JSON (with --ros2-robot; as `swarm run` "
                                        "writes them).")(w)
    w = click.option("--lockstep", is_flag=True,
                     help="Wait for each tick's scan and the shares due (a synchronous "
                          "`--ros2-sim`: repeatable runs).")(w)
    return click.option("--ros2-robot", default=None, metavar="NAMESPACE",
                        help="Drive the ROS 2 robot under NAMESPACE (e.g. /robot_0): its "
                             "scan, odom and rendezvous in, cmd_vel out (docs/ros2.md).")(w)


def sim_options(f):
    """`swarm world --ros2-sim [sync|free]`: the command gets `ros2_sim`, None or a dict of
    `world_server.ros2_sim.serve_ros2`'s options."""
    @functools.wraps(f)
    def wrapper(*args, ros2_sim, cmd_vel_stamped, ros2_domain, ros2_distro, **kw):
        sim = None if ros2_sim is None else {
            "sync": ros2_sim == "sync", "stamped": cmd_vel_stamped, "domain": ros2_domain,
            "distro": ros2_distro}
        return f(*args, ros2_sim=sim, **kw)

    return click.option("--ros2-sim", type=click.Choice(SIM_MODES), default=None,
                        is_flag=False, flag_value="sync",
                        help="Serve the robots as ROS 2 robots (docs/ros2.md): sync steps once "
                             "every robot's cmd_vel has come (repeatable), free runs at the "
                             "`realtime` setting.")(_common(wrapper))


def serve(sim: dict | None):
    """The world's serve function: the native one, or the ROS 2 simulator's."""
    if sim is None:
        from world_server.server import serve as native

        return native
    from world_server.ros2_sim import serve_ros2

    return functools.partial(serve_ros2, **sim)


def run_option(f):
    return click.option("--ros2-sim", type=click.Choice(SIM_MODES), default=None,
                        is_flag=False, flag_value="sync",
                        help="Run the world as a ROS 2 simulator and the agents as ROS 2 "
                             "robots' agents (sync: repeatable; free: at --realtime).")(f)
