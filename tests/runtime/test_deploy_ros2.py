"""`swarm deploy` of ROS 2 robots: the inventory's `[hosts.NAME.ros2]` tables, the command
lines they give, and the order `up` starts them in (no world host)."""

from __future__ import annotations

import subprocess
import tomllib

import pytest

from swarm.runtime.deploy.commands import process_argv
from swarm.runtime.deploy.deployment import Deployment, carriers, goes_on
from swarm.runtime.deploy.inventory import InventoryError, parse_inventory
from swarm.runtime.profiles import DEPLOY_DIR
from tests.conftest import ROOT, swarm_cmd

EXAMPLE = DEPLOY_DIR / "ros2-robots.example.toml"


def inventory(**ros2) -> dict:
    return {"profile": "lan", "settings": {"robots": 2, "iterations": 50},
            "hosts": {"base": {"address": "10.0.0.1", "roles": ["router", "recorder"]},
                      "tb": {"address": "10.0.0.2", "robots": [0, 1],
                             "ros2": {"router": "tcp/localhost:7447", **ros2}}}}


@pytest.mark.unit
def test_the_example_ros2_inventory_parses():
    inv = parse_inventory(tomllib.loads(EXAMPLE.read_text()), EXAMPLE)
    assert inv.field and inv.profile == "lan" and inv.settings.robots == 2
    assert [h.processes for h in inv.hosts] == [["router", "recorder"], ["robot-0"],
                                                ["robot-1"]]
    r0 = inv.host_of("robot-0").ros2
    assert r0 is not None and r0.router == "tcp/localhost:7447" and r0.cmd_vel_stamped
    assert r0.namespace_of(0) == "/robot_0" and dict(r0.limits) == {
        "max_speed": 0.2, "stop_distance": 0.35}
    assert carriers(inv) == ["robot-0", "robot-1"]


@pytest.mark.unit
def test_ros2_command_lines():
    inv = parse_inventory(tomllib.loads(EXAMPLE.read_text()), EXAMPLE)
    agent = process_argv(inv, "robot-1", "lab", "/w/lab")
    assert agent[:4] == ["/opt/swarm-map/.venv/bin/python", "-m", "swarm", "agent"]
    for flag, value in (("--connect", "tcp/localhost:7447"), ("--ros2-robot", "/robot_1"),
                        ("--id", "1"), ("--run-id", "lab"), ("--config", "/w/lab/config.json"),
                        ("--zenoh-config", "/w/lab/zenoh/robot-1.json5"),
                        ("--max-speed", "0.2"), ("--stop-distance", "0.35"),
                        ("--ros2-domain", "0"), ("--ros2-distro", "jazzy"),
                        ("--checkpoint-dir", "/w/lab/checkpoints")):
        assert agent[agent.index(flag) + 1] == value, flag
    assert "--cmd-vel-stamped" in agent and "--join-timeout" not in agent
    plain = parse_inventory(inventory(), "hosts.toml")
    assert "--cmd-vel-stamped" not in process_argv(plain, "robot-0", "r", "/w")
    recorder = process_argv(inv, "recorder", "lab", "/w/lab")
    assert recorder[recorder.index("--config") + 1] == "/w/lab/config.json"
    assert recorder[recorder.index("--connect") + 1] == "tcp/192.168.1.10:7447"
    # every flag is one `swarm agent` has: --help parses them all and runs nothing
    proc = subprocess.run(swarm_cmd(*agent[3:], "--help"),
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.unit
def test_safety_limits_reach_the_agent_exactly():
    limits = {"max_speed": 0.1234567, "stop_distance": 1234567.25, "stale_after": 1e-7,
              "lost_after": 3}
    agent = process_argv(parse_inventory(inventory(**limits), "hosts.toml"), "robot-1", "r",
                         "/w")
    for name, value in limits.items():
        assert float(agent[agent.index(f"--{name.replace('_', '-')}") + 1]) == value, name


@pytest.mark.unit
@pytest.mark.parametrize("edit, field", [
    (lambda d: d["hosts"]["tb"]["ros2"].pop("router"), "hosts.tb.ros2.router: missing"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(router="localhost"), "hosts.tb.ros2.router"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(router="tcp/h:99999"), "hosts.tb.ros2.router"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(namespace="/tb"), "hosts.tb.ros2.namespace"),
    (lambda d: d["hosts"]["tb"].update(robots=[0], ros2={"router": "tcp/h:1",
                                                         "namespace": "tb"}),
     "hosts.tb.ros2.namespace"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(cmd_vel_stamped="yes"),
     "hosts.tb.ros2.cmd_vel_stamped"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(domain=300), "hosts.tb.ros2.domain"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(distro="iron"), "hosts.tb.ros2.distro"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(max_speed=-1), "hosts.tb.ros2.max_speed"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(stop_distance=True),
     "hosts.tb.ros2.stop_distance"),
    (lambda d: d["hosts"]["tb"]["ros2"].update(speed=1), "hosts.tb.ros2.speed: unknown"),
    (lambda d: d["hosts"]["tb"].update(ros2="tcp/h:1"), "hosts.tb.ros2: expected a table"),
    (lambda d: d["hosts"]["base"]["roles"].append("world"), "hosts.base.roles: 'world'"),
    (lambda d: d.update(profile="secure", certs="c"), ".profile: 'secure'"),
    (lambda d: (d["settings"].update(robots=3),
                d["hosts"].update(pi={"address": "10.0.0.3", "robots": [2]})),
     "hosts.pi.ros2: missing"),
    (lambda d: d["hosts"]["base"].update(robots=[1], ros2={"router": "tcp/h:1"}),
     "robot 1 is also on"),
])
def test_ros2_inventory_errors_name_the_field(edit, field):
    data = inventory()
    edit(data)
    with pytest.raises(InventoryError, match=field.replace("(", r"\(").replace(")", r"\)")):
        parse_inventory(data, "hosts.toml")


@pytest.mark.proc
def test_a_bad_ros2_inventory_exits_2_naming_the_field(tmp_path):
    bad = tmp_path / "hosts.toml"
    bad.write_text(EXAMPLE.read_text().replace('cmd_vel_stamped = true\nmax_speed = 0.2\n'
                                               'stop_distance = 0.35\n',
                                               'cmd_vel_stamped = 1\n', 1))
    assert "cmd_vel_stamped = 1" in bad.read_text()
    proc = subprocess.run(swarm_cmd("deploy", "status", str(bad)), capture_output=True,
                          text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert "hosts.tb3-1.ros2.cmd_vel_stamped: expected true or false" in proc.stderr


@pytest.mark.unit
def test_up_starts_router_recorder_then_the_ros2_agents(tmp_path):
    """With a fake runner: no world is started, config.json goes to the recorder and the
    agents, and the run goes on while an agent runs."""
    data = inventory()
    data.update(run_id="field", out=str(tmp_path / "out"))
    inv = parse_inventory(data, tmp_path / "hosts.toml")
    calls: list[list[str]] = []

    def runner(argv):
        calls.append(argv)
        out = ""
        if "&& pwd" in argv[-1]:
            out = f"/home/x/{argv[-2]}/field\n"
        elif "echo ready" in argv[-1]:
            out = "ready\n"
        return subprocess.CompletedProcess(argv, 0, out, "")

    Deployment(inv, runner=runner, echo=lambda _: None).up()
    started = [c[-1].split("pids/")[1].split(".")[0] for c in calls
               if c[0] == "ssh" and "setsid" in c[-1]]
    assert started == ["router", "recorder", "robot-0"]  # robot-1 in the same script
    agents = next(c[-1] for c in calls if c[0] == "ssh" and "pids/robot-0" in c[-1])
    assert "--ros2-robot /robot_0" in agents and "--ros2-robot /robot_1" in agents
    configs = [c[-1] for c in calls if c[0] == "scp" and any(a.endswith("config.json")
                                                             for a in c)]
    assert sorted(configs) == ["10.0.0.1:/home/x/10.0.0.1/field/",
                               "10.0.0.2:/home/x/10.0.0.2/field/"]
    assert goes_on({"robot-1": ("running", "7")}, inv)
    assert not goes_on({"world": ("running", "7"), "robot-0": ("exited", "0")}, inv)
