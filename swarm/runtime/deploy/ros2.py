"""The ROS 2 robots of a deployment: a host's `[hosts.NAME.ros2]` table says that its agents
drive ROS 2 robots (`swarm agent --ros2-robot NAMESPACE`) through each robot's rmw_zenoh
router rather than join a world server (docs/ros2.md, on real robots).

Such a deployment is a field run: every robot is a ROS 2 robot, there is no world host, and
the recorder takes the run's settings from the deployment's `config.json` (`swarm record
--config`), since no world answers `world/info`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from swarm.core.ros2_names import DEFAULT_DISTRO, DISTROS, check_name

FIELDS = {"router", "namespace", "cmd_vel_stamped", "domain", "distro", "max_speed",
          "stop_distance", "stale_after", "lost_after"}
LIMITS = ("max_speed", "stop_distance", "stale_after", "lost_after")  # `swarm agent` flags
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/(\[[0-9a-fA-F:.]+\]|[^:/\[\]]+)"
                       r":(\d{1,5})$")


@dataclass(frozen=True)
class Ros2Robots:
    """How a host's agents reach their robots: the same for every robot on the host."""

    router: str  # the endpoint of the robots' rmw_zenoh router that the agents dial
    namespace: str | None = None  # one robot's namespace [/robot_K]
    cmd_vel_stamped: bool = False
    domain: int = 0
    distro: str = DEFAULT_DISTRO
    limits: tuple[tuple[str, float], ...] = ()  # the safety flags given, in LIMITS order

    def namespace_of(self, k: int) -> str:
        return self.namespace or f"/robot_{k}"

    def agent_args(self, k: int) -> list[str]:
        """`swarm agent` arguments for robot k, after its common ones."""
        args = ["--ros2-robot", self.namespace_of(k), "--id", str(k),
                "--ros2-domain", str(self.domain), "--ros2-distro", self.distro]
        if self.cmd_vel_stamped:
            args.append("--cmd-vel-stamped")
        for name, value in self.limits:
            args += [f"--{name.replace('_', '-')}", repr(value)]  # exact: a safety limit
        return args


def parse_ros2(table: Any, robots: tuple[int, ...], where: str,
               error: type[ValueError]) -> Ros2Robots:
    """A host's `ros2` table; `error` (the inventory's) names the field that is wrong."""
    where = f"{where}.ros2"
    if not isinstance(table, Mapping):
        raise error(f"{where}: expected a table (router = \"tcp/localhost:7447\", ...)")
    for key in table:
        if key not in FIELDS:
            raise error(f"{where}.{key}: unknown field (expected one of "
                        f"{', '.join(sorted(FIELDS))})")

    def get(key: str, kind: type, what: str, default: Any) -> Any:
        value = table.get(key, default)
        if (kind is not bool and isinstance(value, bool)) or not isinstance(value, kind):
            raise error(f"{where}.{key}: expected {what}, got {value!r}")
        return value

    if not robots:
        raise error(f"{where}: the host runs no robot (give its `robots`)")
    router = get("router", str, "the endpoint of the robot's rmw_zenoh router, e.g. "
                 "\"tcp/localhost:7447\"", None) if "router" in table else None
    if router is None:
        raise error(f"{where}.router: missing (the endpoint of the robot's rmw_zenoh router "
                    "that its agent dials, e.g. \"tcp/localhost:7447\")")
    m = _ENDPOINT.match(router)
    if m is None or not 0 < int(m.group(3)) <= 65535:
        raise error(f"{where}.router: {router!r} is not <protocol>/<host>:<port>, e.g. "
                    "tcp/localhost:7447")
    namespace = None
    if "namespace" in table:
        namespace = get("namespace", str, "a ROS 2 namespace such as \"/robot_0\"", None)
        if len(robots) != 1:
            raise error(f"{where}.namespace: one namespace for robots {list(robots)}; leave "
                        "it out (robot K is /robot_K) or give each robot a host table")
        try:
            check_name(namespace, f"{where}.namespace")
        except ValueError as exc:
            raise error(str(exc)) from None
        if namespace == "/":
            raise error(f"{where}.namespace: '/' is no robot's namespace")
    domain = get("domain", int, "a ROS_DOMAIN_ID in 0..232", 0)
    if not 0 <= domain <= 232:
        raise error(f"{where}.domain: {domain} is not a ROS_DOMAIN_ID in 0..232")
    distro = get("distro", str, "a ROS 2 distribution name", DEFAULT_DISTRO)
    if distro not in DISTROS:
        raise error(f"{where}.distro: {distro!r} is not one of {', '.join(DISTROS)}")
    limits = []
    for name in LIMITS:
        if name in table:
            value = get(name, (int, float), "a number >= 0", None)  # type: ignore[arg-type]
            if not value >= 0:
                raise error(f"{where}.{name}: {value} is not >= 0")
            limits.append((name, float(value)))
    return Ros2Robots(router=router, namespace=namespace,
                      cmd_vel_stamped=get("cmd_vel_stamped", bool, "true or false", False),
                      domain=domain, distro=distro, limits=tuple(limits))


def check_field_run(hosts: tuple[Any, ...], profile: str, src: str,
                    error: type[ValueError]) -> None:
    """A deployment with ROS 2 robots has only ROS 2 robots and no world host; and not the
    secure profile, whose router admits only the run's own keys, not rmw_zenoh's."""
    ros2 = [h for h in hosts if h.ros2 is not None]
    if not ros2:
        return
    native = [h.name for h in hosts if h.ros2 is None and h.robots]
    if native:
        raise error(f"{src}: hosts.{native[0]}.ros2: missing, while hosts."
                    f"{ros2[0].name} runs ROS 2 robots; a deployment's robots are all ROS 2 "
                    "robots (no world server) or none")
    worlds = [h.name for h in hosts if "world" in h.roles]
    if worlds:
        raise error(f"{src}: hosts.{worlds[0]}.roles: 'world' with ROS 2 robots (hosts."
                    f"{ros2[0].name}.ros2): the robots are the world; leave the role out")
    if profile == "secure":
        raise error(f"{src}.profile: 'secure' with ROS 2 robots (hosts.{ros2[0].name}.ros2):"
                    " its router admits only the run's keys, not rmw_zenoh's; use 'lan'")
