"""deploy/: certificates, the secure profile's guarantees, the inventory and the SSH launcher
(against real sshd daemons in network namespaces when run as root). The profile files
themselves are tests/runtime/test_profiles.py's."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest

from swarm.core.keys import Keys, Topics
from swarm.runlog.reader import open_run
from swarm.runlog.summary import comparable
from swarm.runtime.deploy.commands import (
    download_argv,
    process_argv,
    signal_script,
    ssh_argv,
    start_script,
    status_script,
    upload_argv,
)
from swarm.runtime.deploy.deployment import Deployment
from swarm.runtime.deploy.inventory import (
    InventoryError,
    load_inventory,
    parse_inventory,
    router_endpoint,
)
from swarm.runtime.profiles import (
    DEPLOY_DIR,
    DeployError,
    render_profile,
)
from tests.conftest import ROOT, run_swarm, swarm_cmd
from tests.netns import SUBNET, Lab, make_certs, netns_unavailable

BASE = ("--world", "rooms1", "--robots", "3", "--iterations", "260", "--seed", "3")
EXAMPLE = DEPLOY_DIR / "hosts.example.toml"


def figures(summary: dict) -> dict:
    """What a same-seed run must reproduce on any topology: `comparable` (every figure,
    digest and curve), less what only says where and when it ran."""
    return comparable(summary)


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed; `make deploy-deps` installs it")
    return make_certs(tmp_path_factory.mktemp("certs"), 10, f"{SUBNET}.1")


def read_conf(path: Path) -> dict:
    lines = [ln for ln in path.read_text().splitlines() if not ln.lstrip().startswith("//")]
    return json.loads("\n".join(lines))


# -- certificates (the profiles themselves: tests/runtime/test_profiles.py) ------------

@pytest.mark.proc  # openssl and sh, no network
def test_make_certs_writes_v3_certificates_per_role(certs):
    text = subprocess.run(["openssl", "x509", "-in", str(certs / "robot-7.crt"), "-noout",
                           "-text"], capture_output=True, text=True, check=True).stdout
    assert "Version: 3" in text and "CN = robot-7" in text
    assert "DNS:localhost" in text and "IP Address:127.0.0.1" in text
    assert f"IP Address:{SUBNET}.1" in text
    assert "CA:FALSE" in text and "TLS Web Client Authentication" in text
    ok = subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.crt"),
                         str(certs / "router.crt")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    users = dict(ln.split(":", 1) for ln in (certs / "users.txt").read_text().split())
    assert set(users) == {"world", "recorder"} | {f"robot-{k}" for k in range(10)}
    before = (certs / "robot-7.crt").read_bytes()
    subprocess.run(["sh", str(DEPLOY_DIR / "make-certs.sh"), "-o", str(certs), "-n", "10"],
                   check=True, capture_output=True)
    assert (certs / "robot-7.crt").read_bytes() == before, "existing certificates are kept"


# -- the secure profile holds ---------------------------------------------------------

class Secure:
    """A secure router on loopback and clients of any role, in this process."""

    def __init__(self, certs: Path, out: Path):
        import zenoh

        from swarm.runtime.transport.config import free_tcp_endpoint, zenoh_config

        self.zenoh, self.zconf = zenoh, zenoh_config
        self.certs, self.out = certs, out
        self.endpoint = "tls/" + free_tcp_endpoint().removeprefix("tcp/")
        self.sessions: list = []
        conf = render_profile("secure", "router", certs, out_dir=out, robots=10)
        self.router = zenoh.open(zenoh_config(mode="router", listen=[self.endpoint],
                                              config_file=str(conf)))

    def client(self, role: str, **edit) -> object:
        """Open a client of `role`; `edit` replaces TLS or auth fields of its config."""
        conf = read_conf(render_profile("secure", role, self.certs, out_dir=self.out))
        for key, value in edit.items():
            section = (conf["transport"]["auth"]["usrpwd"] if key == "password"
                       else conf["transport"]["link"]["tls"])
            if value is None:
                section.pop(key, None)
            else:
                section[key] = value
        path = self.out / f"{role}-edited.json5"
        path.write_text(json.dumps(conf))
        s = self.zenoh.open(self.zconf(mode="client", connect=[self.endpoint],
                                       config_file=str(path), connect_timeout_ms=0))
        self.sessions.append(s)
        return s

    def close(self) -> None:
        for s in self.sessions:
            s.close()
        self.router.close()


@pytest.fixture
def secure(certs, tmp_path):
    s = Secure(certs, tmp_path)
    try:
        yield s
    finally:
        s.close()


@pytest.mark.net
def test_secure_router_refuses_bad_certificates_and_passwords(secure, certs, tmp_path):
    from swarm.runtime.transport.config import TransportError

    secure.client("robot-7")  # the right certificate and password: it opens
    other = make_certs(tmp_path / "other-ca", 8)  # same names, another CA
    cases = {
        "wrong password": {"password": "not-the-password"},
        "certificate of another CA": {"connect_certificate": str(other / "robot-7.crt"),
                                      "connect_private_key": str(other / "robot-7.key")},
        "no client certificate": {"connect_certificate": None, "connect_private_key": None,
                                  "enable_mtls": False},
        "server not trusted": {"root_ca_certificate": str(other / "ca.crt")},
    }
    for what, edit in cases.items():
        with pytest.raises((secure.zenoh.ZError, TransportError)):
            secure.client("robot-7", **edit)
            pytest.fail(f"a client with a {what} could connect")


@pytest.mark.net
def test_robot_7_cannot_publish_under_robot_8s_keys(secure):
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def keep(sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def wait_for(want: set[str], payload: bytes, send) -> None:
        deadline = time.monotonic() + 60  # ends a hung test only
        while not want <= {k for k, p in list(got) if p == payload}:
            assert time.monotonic() < deadline, f"{want} never arrived: {got}"
            send()
            time.sleep(0.05)

    keys = Keys("acl-test")
    world = secure.client("world")
    robot8 = secure.client("robot-8")
    robot9 = secure.client("robot-9")
    subs = [world.declare_subscriber(keys.all_cmds, keep),
            robot8.declare_subscriber(keys.sense(8), keep),
            robot8.declare_subscriber(keys.shares_to(8), keep),
            robot9.declare_subscriber(keys.shares_to(9), keep)]
    robot7 = secure.client("robot-7")
    ok = [keys.cmd(7), keys.share(7, 9), keys.share(7, 8)]  # robot 7's own: these arrive

    def warm() -> None:  # until every route through the router is up
        for key in ok:
            robot7.put(key, b"warm")
        world.put(keys.sense(8), b"warm")  # the world may sense for robot 8

    wait_for({*ok, keys.sense(8)}, b"warm", warm)
    # each forbidden put is followed by an allowed one to the same subscriber: the router
    # keeps a session's order, so a forbidden put it let through arrives before that one
    for bad, good in zip((keys.cmd(8), keys.share(8, 9), keys.sense(8)), ok, strict=True):
        robot7.put(bad, b"test")
        robot7.put(good, b"test")
    wait_for(set(ok), b"test", lambda: None)
    for s in subs:
        s.undeclare()
    assert sorted(k for k, p in got if p == b"test") == sorted(ok), got
    # the world's run info, put at its start, reaches whoever subscribes to everything
    recorder = secure.client("recorder")
    sub = recorder.declare_subscriber(keys.everything, keep)
    wait_for({keys.info}, b"info", lambda: world.put(keys.info, b"info"))
    sub.undeclare()


@pytest.mark.net
def test_swarm_run_secure_profile_equals_the_plain_run(certs, tmp_path, swarm_run):
    _, plain = swarm_run(*BASE)
    summary = run_swarm(tmp_path / "run", *BASE, "--profile", "secure", "--certs", str(certs))
    procs = json.loads((tmp_path / "run" / "processes.json").read_text())
    assert procs["endpoint"].startswith("tls/127.0.0.1:")
    router = read_conf(tmp_path / "run" / "zenoh" / "router.json5")
    assert router["access_control"]["enabled"] is True
    assert figures(summary) == figures(plain)
    # the ACL lets the recorder confirm the end, so the world does not wait it out
    assert "did not confirm" not in (tmp_path / "run" / "logs" / "world.log").read_text()


@pytest.mark.net
def test_a_planned_fault_goes_through_the_secure_router(certs, tmp_path):
    """The clock's hold (robot/<k>/hold), the launcher's fault (launcher/fault, alive/
    launcher) and the recorder's receipt (recorder/receipt) pass the access control."""
    summary = run_swarm(tmp_path / "run", "--world", "empty", "--robots", "2",
                        "--iterations", "60", "--kill", "robot-1@30", "--profile", "secure",
                        "--certs", str(certs))
    assert summary["iterations"] == 60
    assert [h[:3] for h in summary["faults"]["fault_holds"]] == [[30, "kill", 1]]
    assert summary["robots"]["1"]["deaths"] == 1 and summary["robots"]["0"]["alive"]
    # the world's put of its info passed the access control (the recorder need not ask)
    assert open_run(tmp_path / "run").topics().get(Topics.raw("world/info"), 0) >= 1


@pytest.mark.net
def test_the_router_loads_the_access_control_of_256_robots(certs, tmp_path):
    import zenoh

    from swarm.core.settings import MAX_ROBOTS
    from swarm.runtime.transport.config import free_tcp_endpoint, zenoh_config

    conf = render_profile("secure", "router", certs, out_dir=tmp_path, robots=MAX_ROBOTS)
    acl = read_conf(conf)["access_control"]
    assert [p["id"] for p in acl["policies"]][-1] == f"robot-{MAX_ROBOTS - 1}"
    endpoint = "tls/" + free_tcp_endpoint().removeprefix("tcp/")
    zenoh.open(zenoh_config(mode="router", listen=[endpoint], config_file=str(conf))).close()


@pytest.mark.proc
def test_run_profile_options_are_checked(tmp_path):
    proc = subprocess.run(swarm_cmd("run", "--profile", "secure", "--certs", str(tmp_path),
                                    "--quiet"), capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and "missing ca.crt" in proc.stderr
    conf = tmp_path / "z.json5"
    conf.write_text("{}")
    proc = subprocess.run(swarm_cmd("run", "--profile", "lan", "--zenoh-config", str(conf)),
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and "not both" in proc.stderr


# -- the inventory ---------------------------------------------------------------------

def inventory(**top) -> dict:
    data = {"profile": "lan", "settings": {"robots": 3},
            "hosts": {"base": {"address": "10.0.0.1", "roles": ["router", "world", "recorder"]},
                      "pi": {"address": "10.0.0.2", "robots": [0, 1, 2]}}}
    data.update(top)
    return data


@pytest.mark.unit
def test_the_example_inventory_parses():
    inv = parse_inventory(tomllib.loads(EXAMPLE.read_text()), EXAMPLE)
    assert inv.profile == "secure" and inv.settings.robots == 4
    assert [h.processes for h in inv.hosts] == [["router", "world", "recorder"],
                                                ["robot-0", "robot-1"], ["robot-2", "robot-3"]]
    assert inv.hosts[2].target == "pi@192.168.1.22" and inv.hosts[1].target == "swarm@192.168.1.21"
    assert router_endpoint(inv) == "tls/192.168.1.10:7447"


@pytest.mark.unit
@pytest.mark.parametrize("edit, field", [
    (lambda d: d["hosts"]["pi"].pop("address"), "hosts.pi.address"),
    (lambda d: d["hosts"]["pi"].update(ssh_port="22"), "hosts.pi.ssh_port"),
    (lambda d: d["hosts"]["pi"].update(ssh_port=70000), "hosts.pi.ssh_port"),
    (lambda d: d["hosts"]["pi"].update(robots=[0, 1]), "no host runs robot(s) 2"),
    (lambda d: d["hosts"]["pi"].update(robots=[0, 1, 2, 3]), "hosts.pi.robots: robot 3"),
    (lambda d: d["hosts"]["pi"].update(roles=["world"]), "'world' must be on exactly one"),
    (lambda d: d["hosts"]["pi"].update(robot=[1]), "hosts.pi.robot: unknown field"),
    (lambda d: d["hosts"]["pi"].update(roles=["robot"]), "hosts.pi.roles"),
    (lambda d: d.update(profile="secure"), ".certs"),
    (lambda d: d.update(profile="wifi"), ".profile"),
    (lambda d: d["settings"].update(iterations=0), "settings"),
    (lambda d: d.update(run_id="a b"), ".run_id"),
    (lambda d: d.update(live="99999"), ".live '99999': port 99999"),
    (lambda d: d.update(live=8765), ".live"),
    (lambda d: d.pop("hosts"), "hosts"),
])
def test_inventory_errors_name_the_field(edit, field):
    data = inventory()
    edit(data)
    with pytest.raises(InventoryError, match=field.replace("(", r"\(").replace(")", r"\)")):
        parse_inventory(data, "hosts.toml")


@pytest.mark.proc
def test_a_bad_inventory_exits_2_naming_the_field(tmp_path):
    bad = tmp_path / "hosts.toml"
    bad.write_text('[settings]\nrobots = 1\n[hosts.a]\nroles = ["router", "world", '
                   '"recorder"]\nrobots = [0]\n')
    proc = subprocess.run(swarm_cmd("deploy", "status", str(bad)), capture_output=True,
                          text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert "hosts.a.address: missing" in proc.stderr


@pytest.mark.unit
def test_command_lines():
    inv = parse_inventory(tomllib.loads(EXAMPLE.read_text()), EXAMPLE)
    host = inv.host_of("robot-2")
    argv = ssh_argv(host, "echo hi")
    assert argv[:5] == ["ssh", "-o", "BatchMode=yes", "-o", "ConnectTimeout=10"]
    assert argv[-2:] == ["pi@192.168.1.22", "echo hi"] and "22" in argv
    agent = process_argv(inv, "robot-2", "r1", "/w/r1")
    assert agent[:4] == ["/opt/swarm-map/.venv/bin/python", "-m", "swarm", "agent"]
    for flag, value in (("--connect", "tls/192.168.1.10:7447"), ("--mode", "client"),
                        ("--id", "2"), ("--zenoh-config", "/w/r1/zenoh/robot-2.json5")):
        assert agent[agent.index(flag) + 1] == value
    router = process_argv(inv, "router", "r1", "/w/r1")
    assert router[router.index("--listen") + 1] == "tls/0.0.0.0:7447"
    world = process_argv(inv, "world", "r1", "/w/r1")
    assert world[world.index("--config") + 1] == "/w/r1/config.json"
    patient = dataclasses.replace(inv, join_timeout=1234567.25)  # passed on exactly
    for name in ("world", "robot-2"):
        argv = process_argv(patient, name, "r1", "/w/r1")
        assert float(argv[argv.index("--join-timeout") + 1]) == 1234567.25, name
    assert "--live" not in process_argv(inv, "recorder", "r1", "/w/r1")
    live = dataclasses.replace(inv, live="127.0.0.1:8765")
    recorder = process_argv(live, "recorder", "r1", "/w/r1")
    assert recorder[recorder.index("--live") + 1] == "127.0.0.1:8765"
    assert "--live-insecure" not in recorder
    script = start_script("robot-2", agent, "/w/r1")
    assert script.startswith("cd /w/r1 && ") and "setsid sh -c" in script
    assert "> logs/robot-2.log" in script and "echo $? > pids/robot-2.rc" in script
    up = upload_argv(host, ["a.json5"], "/w/r1/zenoh")
    assert up[0] == "scp" and up[-1] == "pi@192.168.1.22:/w/r1/zenoh/" and "-P" in up
    down = download_argv(host, ["/w/r1/logs/*.log"], "out")
    assert down[-2:] == ["pi@192.168.1.22:/w/r1/logs/*.log", "out"]


@pytest.mark.proc
def test_start_status_signal_scripts_work_in_sh(tmp_path):
    """The remote side of the launcher, run by a local sh: detached start, status, SIGTERM."""
    for sub in ("logs", "pids"):
        (tmp_path / sub).mkdir()
    d = str(tmp_path)

    def sh(script: str) -> str:
        return subprocess.run(["sh", "-c", script], capture_output=True, text=True,
                              timeout=20).stdout

    # a process that ends only when signalled: a start that waited for it would hang (sh's
    # timeout ends the test), and status must find it running
    sh(start_script("sleeper", ["sleep", "3600"], d))
    deadline = time.monotonic() + 30  # until start's detached child wrote its pid
    while "running" not in (st := sh(status_script(["sleeper", "ghost"], d))):
        assert "exited" not in st and time.monotonic() < deadline, st
        time.sleep(0.05)
    assert "ghost absent" in st
    sh(signal_script(["sleeper"], d))
    deadline = time.monotonic() + 30
    while "exited" not in (st := sh(status_script(["sleeper"], d))):
        assert time.monotonic() < deadline, st
        time.sleep(0.05)
    assert st.split() == ["sleeper", "exited", "143"]  # 128 + SIGTERM


@pytest.mark.unit
def test_up_runs_the_commands_in_order(tmp_path):
    """Deployment with a fake runner: what it asks each host to do, in order."""
    data = inventory(run_id="order", out=str(tmp_path / "out"))
    inv = parse_inventory(data, tmp_path / "hosts.toml")
    calls: list[list[str]] = []

    def runner(argv):
        calls.append(argv)
        out = ""
        script = argv[-1]
        if "&& pwd" in script:
            out = f"/home/x/{argv[-2]}/order\n"
        elif "echo ready" in script:
            out = "ready\n"
        return subprocess.CompletedProcess(argv, 0, out, "")

    Deployment(inv, runner=runner, echo=lambda _: None).up()
    started = [c[-1].split("pids/")[1].split(".")[0] for c in calls
               if c[0] == "ssh" and "setsid" in c[-1]]
    assert started == ["router", "recorder", "world", "robot-0"]
    assert sum("setsid" in c[-1] for c in calls if c[-2] == "10.0.0.2") == 1  # agents at once
    uploads = [c for c in calls if c[0] == "scp"]
    assert any(c[-1] == "10.0.0.2:/home/x/10.0.0.2/order/zenoh/" for c in uploads)
    state = json.loads((tmp_path / "out" / "deploy.json").read_text())
    assert state["state"] == "up" and state["rundirs"]["pi"] == "/home/x/10.0.0.2/order"
    with pytest.raises(DeployError, match="already up"):
        Deployment(inv, runner=runner, echo=lambda _: None, fresh=True).up()


@pytest.mark.proc
@pytest.mark.parametrize("unit", ["swarm-agent@.service", "swarm-router.service",
                                  "swarm-world.service", "swarm-recorder.service"])
def test_systemd_units_start_real_commands(unit, tmp_path):
    """Each unit's ExecStart, with its variables filled in, is a command line swarm accepts."""
    import shlex

    text = (DEPLOY_DIR / "systemd" / unit).read_text()
    env = dict(ln.split("=", 1) for ln in (DEPLOY_DIR / "systemd" / "swarm.env.example")
               .read_text().splitlines() if ln and not ln.startswith("#"))
    env["STATE_DIRECTORY"] = str(tmp_path)
    line = next(ln for ln in text.splitlines() if ln.startswith("ExecStart="))
    inner = shlex.split(line.removeprefix("ExecStart=/bin/sh -c "))[0]
    assert inner.startswith('exec "$SWARM_PYTHON" -m swarm ')
    for name, value in sorted(env.items(), key=lambda kv: -len(kv[0])):
        inner = inner.replace(f'"${name}"', shlex.quote(value)).replace(f"${name}", value)
    argv = shlex.split(inner.replace("%i", "3"))[4:]  # after `exec PYTHON -m swarm`
    conf = tmp_path / "c.json5"
    conf.write_text("{}")
    argv = [conf.as_posix() if a.startswith("/etc/swarm/") else a for a in argv]
    proc = subprocess.run(swarm_cmd(*argv, "--help"), capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, f"{unit}: {argv}: {proc.stderr}"


# -- the SSH launcher against real sshd daemons -----------------------------------------

SSHD_CONFIG = """\
ListenAddress {address}
Port 22
HostKey {dir}/host_key
AuthorizedKeysFile {dir}/authorized_keys
PidFile {dir}/sshd-{name}.pid
PermitRootLogin prohibit-password
PasswordAuthentication no
KbdInteractiveAuthentication no
UsePAM no
StrictModes no
Subsystem sftp internal-sftp
LogLevel ERROR
"""


def ssh_defaults(d: Path) -> str:
    """An inventory's [defaults] for the hosts of `ssh_lab` (its key and known hosts in d)."""
    return f"""[defaults]
user = "root"
python = "{sys.executable}"
identity = "{d / 'id'}"
ssh_options = ["-o", "UserKnownHostsFile={d / 'known_hosts'}",
               "-o", "StrictHostKeyChecking=accept-new", "-o", "LogLevel=ERROR"]"""


@pytest.fixture(scope="module")
def ssh_lab(tmp_path_factory):
    """Hosts srv, h1, h2 each with an sshd on its address, and an operator host `op`."""
    why = netns_unavailable()
    sshd = shutil.which("sshd") or "/usr/sbin/sshd"
    if why:
        pytest.skip(why)
    if not os.path.exists(sshd) or shutil.which("ssh") is None:
        pytest.skip("openssh-server is not installed; `make deploy-deps` installs it")
    d = tmp_path_factory.mktemp("ssh")
    subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(d / "host_key")],
                   check=True)
    subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(d / "id")],
                   check=True)
    shutil.copy(d / "id.pub", d / "authorized_keys")
    os.makedirs("/run/sshd", mode=0o755, exist_ok=True)  # sshd's privilege separation dir
    lab = Lab(f"{os.getpid()}d")
    try:
        for name in ("srv", "h1", "h2", "op"):
            host = lab.add(name)
            if name == "op":
                continue
            cfg = d / f"sshd-{name}.conf"
            cfg.write_text(SSHD_CONFIG.format(address=host.address, dir=d, name=name))
            lab.run(name, [sshd, "-D", "-e", "-f", str(cfg)], d / f"sshd-{name}.log")
        deadline = time.monotonic() + 20
        for name in ("srv", "h1", "h2"):
            while True:  # sshd listens once its port is bound
                ss = subprocess.run(lab.argv(name, ["ss", "-tlnH"]), capture_output=True,
                                    text=True).stdout
                if ":22 " in ss:
                    break
                assert time.monotonic() < deadline, (d / f"sshd-{name}.log").read_text()
                time.sleep(0.1)
        yield lab, d
    finally:
        lab.close()


@pytest.mark.net
def test_deploy_up_status_down_over_ssh(ssh_lab, certs, tmp_path, swarm_run):
    """`swarm deploy` on an operator host starts a secure run over SSH on three others; the
    logs and the MCAP come back and the run equals the same seed on one machine."""
    lab, d = ssh_lab
    _, local = swarm_run(*BASE)
    hosts = {n: lab.hosts[n].address for n in ("srv", "h1", "h2")}
    out = tmp_path / "out"
    inv = tmp_path / "hosts.toml"
    inv.write_text(f"""
run_id = "deploy-test-{os.getpid()}"
profile = "secure"
certs = "{certs}"
out = "{out}"
join_timeout = 60
[settings]
world = "rooms1"
robots = 3
iterations = 260
seed = 3
realtime = 2  # paced: `status` must find the run still going (pacing is not a figure)
[zenoh]
transport = {{ shared_memory = {{ enabled = false }} }}
{ssh_defaults(d)}
[hosts.station]
address = "{hosts['srv']}"
roles = ["router", "world", "recorder"]
workdir = "{tmp_path / 'station'}"
[hosts.pi-1]
address = "{hosts['h1']}"
robots = [0, 1]
workdir = "{tmp_path / 'pi-1'}"
[hosts.pi-2]
address = "{hosts['h2']}"
robots = [2]
workdir = "{tmp_path / 'pi-2'}"
""")
    load_inventory(inv)

    def deploy(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
        return subprocess.run(lab.argv("op", swarm_cmd("deploy", *args, str(inv))),
                              capture_output=True, text=True, cwd=ROOT, timeout=timeout)

    began = time.monotonic()
    up = deploy("up")
    t_up = time.monotonic() - began
    assert up.returncode == 0, up.stderr + up.stdout
    st = deploy("status")
    assert st.returncode == 0 and "robot-2" in st.stdout and "pi-2" in st.stdout, st.stdout
    deadline = time.monotonic() + 150
    while deploy("status").returncode == 0:  # 0 while the world runs
        assert time.monotonic() < deadline, "the deployed run did not end"
        time.sleep(1.0)
    t_run = time.monotonic() - began
    down = deploy("down")
    wall = time.monotonic() - began
    assert down.returncode == 0, down.stderr + down.stdout
    assert (out / "run.mcap").exists() and (out / "summary.json").exists()
    assert {"router.log", "world.log", "recorder.log", "robot-0.log", "robot-2.log"} <= {
        p.name for p in (out / "logs").iterdir()}
    # each host got only its own secrets
    pi2 = tmp_path / "pi-2" / f"deploy-test-{os.getpid()}" / "certs"
    assert sorted(p.name for p in pi2.iterdir()) == ["ca.crt", "robot-2.crt", "robot-2.key"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 260
    assert figures(summary) == figures(local)
    print(f"\ndeploy over ssh: up {t_up:.1f} s, run ended {t_run:.1f} s, down done {wall:.1f} s "
          "(260 ticks on 3 hosts)")


# -- `swarm deploy check`, ssh_address, and status of an unreachable host ----------------

@pytest.mark.unit
def test_ssh_address_is_what_ssh_dials_and_address_what_the_robots_dial():
    data = inventory()
    data["hosts"]["base"]["ssh_address"] = "station.example"
    inv = parse_inventory(data, "hosts.toml")
    base = inv.router
    assert ssh_argv(base, "true")[-2:] == ["station.example", "true"]
    assert upload_argv(base, ["a"], "/w")[-1] == "station.example:/w/"
    assert router_endpoint(inv) == "tcp/10.0.0.1:7447"
    agent = process_argv(inv, "robot-0", "r1", "/w/r1")
    assert agent[agent.index("--connect") + 1] == "tcp/10.0.0.1:7447"
    assert inv.host_of("robot-0").target == "10.0.0.2"  # without it, ssh dials address
    data["hosts"]["base"]["ssh_address"] = 7
    with pytest.raises(InventoryError, match="hosts.base.ssh_address"):
        parse_inventory(data, "hosts.toml")


def closed_port() -> int:
    import socket

    with socket.socket() as s:  # bound, never listening, then released: nothing answers
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.proc
def test_deploy_check_and_status_name_an_unreachable_host_and_start_nothing(tmp_path):
    port = closed_port()
    inv = tmp_path / "hosts.toml"
    inv.write_text(f"""profile = "lan"
[settings]
robots = 2
[hosts.base]
address = "127.0.0.1"
ssh_port = {port}
roles = ["router", "world", "recorder"]
robots = [0]
[hosts.gone]
address = "no-such-host.invalid"
robots = [1]
""")
    check = subprocess.run(swarm_cmd("deploy", "check", str(inv)), capture_output=True,
                           text=True, cwd=tmp_path, timeout=60)
    assert check.returncode == 1, check.stdout + check.stderr
    assert f"FAIL  base         ssh port {port} does not answer (127.0.0.1:{port}: " \
           "Connection refused)" in check.stdout
    assert "FAIL  gone         no-such-host.invalid does not resolve" in check.stdout
    assert "2 of 3 checks failed" in check.stdout
    status = subprocess.run(swarm_cmd("deploy", "status", str(inv)), capture_output=True,
                            text=True, cwd=tmp_path, timeout=60)
    assert status.returncode == 1
    assert "no `swarm deploy up` of" in status.stdout
    line = next(ln for ln in status.stdout.splitlines() if ln.startswith("router"))
    assert f"unreachable: ssh: connect to host 127.0.0.1 port {port}: Connection refused" \
        in line, status.stdout
    assert not (tmp_path / "runs").exists()  # nothing was started, nothing written


@pytest.mark.unit
def test_deploy_check_reads_what_the_host_answered(tmp_path):
    import socket

    from swarm.runtime.deploy.check import check_host

    with socket.socket() as listener:  # a port that answers, so that ssh is tried
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        data = inventory()
        data["hosts"]["base"].update(address="127.0.0.1", ssh_port=listener.getsockname()[1])
        inv = parse_inventory(data, "hosts.toml")
        asked: list[list[str]] = []

        def answers(stdout: str, stderr: str = "", rc: int = 0):
            def runner(argv):
                asked.append(argv)
                return subprocess.CompletedProcess(argv, rc, stdout, stderr)
            return runner

        ok = check_host(inv, inv.router, answers("ssh-ok\npython-ok 0.1.0\nport-free\n"))
        assert [f.ok for f in ok] == [True] * 4, ok
        assert "BatchMode=yes" in asked[0] and "python-ok" in asked[0][-1]
        busy = check_host(inv, inv.router, answers(
            "ssh-ok\nModuleNotFoundError: No module named 'swarm'\nport-busy [Errno 98] "
            "Address already in use\n"))
        assert [f.ok for f in busy] == [True, True, False, False]
        assert "python3 cannot import swarm: ModuleNotFoundError" in busy[2].what
        assert "router port 7447 cannot be bound: port-busy [Errno 98]" in busy[3].what
        denied = check_host(inv, inv.router, answers("", "root@127.0.0.1: Permission denied "
                                                     "(publickey).", 255))
        assert not denied[-1].ok and "Permission denied (publickey)" in denied[-1].what


@pytest.mark.proc  # openssl
def test_deploy_check_verifies_the_certificates(certs, tmp_path):
    from swarm.runtime.deploy.check import check_certs_valid

    data = inventory(profile="secure", certs=str(certs))
    data["hosts"]["base"]["address"] = f"{SUBNET}.1"  # make_certs named it
    found = check_certs_valid(parse_inventory(data, "hosts.toml"))
    assert found and all(f.ok for f in found), [f.line() for f in found]
    data["hosts"]["base"]["address"] = "10.9.9.9"
    last = check_certs_valid(parse_inventory(data, "hosts.toml"))[-1]
    assert not last.ok and "router.crt does not name 10.9.9.9" in last.what
    other = tmp_path / "other"
    shutil.copytree(certs, other)
    shutil.copy(make_certs(tmp_path / "ca2", 1, "127.0.0.1") / "robot-0.crt", other)
    data["certs"] = str(other)
    bad = [f for f in check_certs_valid(parse_inventory(data, "hosts.toml")) if not f.ok]
    assert any("robot-0.crt: not valid" in f.what for f in bad), bad


@pytest.mark.net
def test_deploy_check_over_ssh_passes_on_reachable_hosts(ssh_lab, tmp_path):
    lab, d = ssh_lab
    inv = tmp_path / "hosts.toml"
    inv.write_text(f"""profile = "lan"
[settings]
robots = 1
{ssh_defaults(d)}
[hosts.station]
address = "{lab.hosts['srv'].address}"
roles = ["router", "world", "recorder"]
[hosts.pi-1]
address = "192.0.2.21"  # what the robots would dial; ssh goes to ssh_address
ssh_address = "{lab.hosts['h1'].address}"
robots = [0]
""")
    proc = subprocess.run(lab.argv("op", swarm_cmd("deploy", "check", str(inv))),
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "every check passed" in proc.stdout and "router port 7447 is free" in proc.stdout
    assert f"ok    pi-1         ssh root@{lab.hosts['h1'].address} logs in" in proc.stdout
