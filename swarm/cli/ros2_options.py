"""The flags of ROS 2 publishing that `swarm ros2 bridge`, `swarm run` and `swarm replay`
share (kept apart from `swarm.cli.ros2`, which the log commands' module cannot import)."""

from __future__ import annotations

import functools

import click

from swarm.cli.common import SwarmError
from swarm.ros2.rmw import DEFAULT_DISTRO, DISTROS


def ros2_options(f):
    """The flags `swarm ros2 bridge` shares with `swarm run --ros2` and `swarm replay`."""
    f = click.option("--ros2-namespace", "namespace", default="", metavar="NS",
                     help="Put every topic under this ROS 2 namespace (e.g. /run_a), so that "
                          "two runs on one domain stay apart [none].")(f)
    f = click.option("--ros2-truth", "truth", is_flag=True,
                     help="Also publish the true start of each robot's map frame: "
                          "world -> robot_k/map on /tf_static.")(f)
    f = click.option("--ros2-distro", "distro", type=click.Choice(DISTROS),
                     default=DEFAULT_DISTRO, show_default=True,
                     help="The ROS 2 distribution of the other side: humble's rmw_zenoh "
                          "writes TypeHashNotSupported where later ones write RIHS01 hashes.")(f)
    return f


def bridge_args(domain: int | None, truth: bool, namespace: str, distro: str) -> list[str] | None:
    """The `swarm ros2 bridge` flags of `--ros2[=DOMAIN]` and its companions (None: off)."""
    from swarm.ros2.translate import run_namespace

    if domain is None:
        if truth or namespace or distro != DEFAULT_DISTRO:
            raise SwarmError("--ros2-truth, --ros2-namespace and --ros2-distro need --ros2")
        return None
    try:
        run_namespace(namespace)
    except ValueError as exc:
        raise SwarmError(str(exc)) from None
    return (["--domain", str(domain), "--ros2-distro", distro]
            + (["--ros2-namespace", namespace] if namespace else [])
            + (["--ros2-truth"] if truth else []))


def run_ros2_options(f):
    """`--ros2[=DOMAIN]` and the other bridge flags of a command that starts a bridge: the
    command receives them as one `ros2` argument, the bridge's flags or None."""
    @functools.wraps(f)
    def wrapper(*args, ros2_domain, domain, truth, namespace, distro, **kw):
        if domain is not None:
            if ros2_domain not in (None, 0, domain):  # --ros2 alone is --ros2=0
                raise SwarmError(f"--ros2={ros2_domain} and --ros2-domain {domain} differ")
            ros2_domain = domain
        ros2 = bridge_args(ros2_domain, truth, namespace, distro)
        if ros2 is not None and kw.get("profile") == "secure":
            # its router denies by default and allows each role only the run's own keys
            raise SwarmError("--ros2: the secure profile's access control has no rules for "
                             "the ROS 2 keys; use the local or lan profile")
        return f(*args, ros2=ros2, **kw)

    wrapper = ros2_options(wrapper)
    wrapper = click.option("--ros2-domain", "domain", type=click.IntRange(0, 232), default=None,
                           metavar="N", help="The same as --ros2=N.")(wrapper)
    return click.option("--ros2", "ros2_domain", type=click.IntRange(0, 232), default=None,
                        is_flag=False, flag_value=0, metavar="[DOMAIN]",
                        help="Also publish the run as ROS 2 topics over rmw_zenoh on this "
                             "ROS_DOMAIN_ID (0 when not given): `swarm ros2 bridge` as one "
                             "more process (docs/ros2.md).")(wrapper)
