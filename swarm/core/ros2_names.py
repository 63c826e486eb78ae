"""ROS 2's names as rmw_zenoh and `swarm` take them: distributions, domain ids, topic and
namespace names (pure: the deploy inventory checks them without any ROS 2 code)."""

from __future__ import annotations

import re

DISTROS = ("humble", "jazzy", "kilted", "rolling")
DEFAULT_DISTRO = "jazzy"
NAME_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def check_distro(distro: str) -> str:
    if distro not in DISTROS:
        raise ValueError(f"ROS 2 distribution {distro!r}: use one of {', '.join(DISTROS)}")
    return distro


def check_domain(domain: int) -> int:
    # ROS_DOMAIN_ID: 0..232 is what DDS port mapping allows, and what ROS 2 documents
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
        raise ValueError(f"ROS 2 domain {domain!r}: an integer in 0..232")
    return domain


def check_name(name: str, what: str = "name") -> str:
    """A fully qualified ROS 2 name (`/robot_0/scan`) or namespace (`/`, `/robot_0`)."""
    if name == "/":
        return name
    if not name.startswith("/") or name.endswith("/") or \
            not all(NAME_TOKEN.fullmatch(t) for t in name[1:].split("/")):
        raise ValueError(f"{what} {name!r}: '/' then tokens of letters, digits and '_' "
                         "separated by '/'")
    return name
