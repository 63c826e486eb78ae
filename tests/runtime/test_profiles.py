"""Zenoh configuration profiles (swarm/runtime/profiles.py): the file of each role under
local, lan and secure, the router's access control for a run of N robots, and the rules
checked against the keys a run really uses (swarm/core/keys.py). No session is opened:
a certificate directory here holds placeholder files (the secure profile only names them;
real certificates and a secure router are tests/runtime/test_deploy.py's)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from swarm.core.keys import Keys
from swarm.runtime.profiles import (
    PROFILES,
    DeployError,
    access_control,
    check_certs,
    check_role,
    endpoint_protocol,
    merge_config,
    profile_mode,
    render_profile,
    role_rules,
    roles_of,
)

pytestmark = pytest.mark.unit


def read_conf(path: Path) -> dict:
    lines = [ln for ln in path.read_text().splitlines() if not ln.lstrip().startswith("//")]
    return json.loads("\n".join(lines))


def fake_certs(d: Path, robots: int) -> Path:
    """What deploy/make-certs.sh leaves, as placeholders: a certificate and key per role,
    a password per client role, the router's users.txt."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "ca.crt").write_text("ca")
    for role in roles_of(robots):
        (d / f"{role}.crt").write_text(role)
        (d / f"{role}.key").write_text(role)
        if role != "router":
            (d / f"{role}.password").write_text(f"pw-of-{role}\n")
    (d / "users.txt").write_text("\n".join(f"{r}:pw-of-{r}" for r in roles_of(robots)[1:]))
    return d


@pytest.fixture
def certs(tmp_path) -> Path:
    return fake_certs(tmp_path / "certs", 10)


# -- roles and the plain profiles -------------------------------------------------------------

def test_roles():
    assert roles_of(3) == ["router", "world", "recorder", "robot-0", "robot-1", "robot-2"]
    assert roles_of(0) == ["router", "world", "recorder"]
    for role in ("router", "world", "recorder", "robot-0", "robot-63"):
        assert check_role(role) == role
    for bad in ("robot-x", "robot-", "robot--1", "Router", "robot", " world", "agent-1"):
        with pytest.raises(DeployError, match="expected router, world, recorder or robot-K"):
            check_role(bad)


def test_local_and_lan_profiles_are_the_templates(tmp_path):
    local = read_conf(render_profile("local", "robot-0", out_dir=tmp_path))
    assert local["listen"]["endpoints"] == ["tcp/127.0.0.1:0"] and local["mode"] == "peer"
    lan = read_conf(render_profile("lan", "world", out_dir=tmp_path,
                                   extra={"transport": {"shared_memory": {"enabled": False}}}))
    assert lan["listen"]["endpoints"] == ["tcp/0.0.0.0:0"]
    assert lan["scouting"]["multicast"]["enabled"] is False
    assert lan["transport"]["shared_memory"]["enabled"] is False
    # the same template for every role, and no access control outside `secure`
    for profile in ("local", "lan"):
        files = [read_conf(render_profile(profile, r, out_dir=tmp_path / profile))
                 for r in roles_of(2)]
        assert all(f == files[0] for f in files) and "access_control" not in files[0]
        assert sorted(p.name for p in (tmp_path / profile).iterdir()) == sorted(
            f"{r}.json5" for r in roles_of(2))


def test_bad_profiles_and_roles_are_refused(tmp_path):
    with pytest.raises(DeployError, match="profile 'wan': expected one of local, lan, secure"):
        render_profile("wan", "world", out_dir=tmp_path)
    with pytest.raises(DeployError, match="role 'robot-x'"):
        render_profile("lan", "robot-x", out_dir=tmp_path)
    with pytest.raises(DeployError, match="role 'robot-x'"):
        role_rules("robot-x")
    with pytest.raises(DeployError, match="secure profile needs a certificate directory"):
        render_profile("secure", "world", out_dir=tmp_path)
    assert not list(tmp_path.iterdir()), "nothing written for a refused profile"


def test_modes_and_protocols_per_profile():
    assert PROFILES == ("local", "lan", "secure")
    for role in roles_of(2):
        assert profile_mode("local", role) is None and profile_mode("lan", role) is None
        assert profile_mode("secure", role) == (None if role == "router" else "client")
    assert [endpoint_protocol(p) for p in PROFILES] == ["tcp", "tcp", "tls"]


def test_extra_config_is_merged_object_by_object():
    base = {"mode": "peer", "transport": {"link": {"tx": {"lease": 10_000}, "rx": 1}}}
    merged = merge_config(base, {"transport": {"link": {"tx": {"lease": 1000}}},
                                 "listen": {"endpoints": []}, "mode": {"not": "merged"}})
    assert merged == {"mode": {"not": "merged"}, "listen": {"endpoints": []},
                      "transport": {"link": {"tx": {"lease": 1000}, "rx": 1}}}
    assert base["transport"]["link"]["tx"]["lease"] == 10_000, "the base is left as it was"


# -- secure ---------------------------------------------------------------------------------

def test_secure_profile_files_per_role(certs, tmp_path):
    router = read_conf(render_profile("secure", "router", certs, out_dir=tmp_path, robots=9,
                                      certs_at="/srv/certs"))
    assert router["mode"] == "router"
    tls = router["transport"]["link"]["tls"]
    assert tls["listen_certificate"] == "/srv/certs/router.crt" and tls["enable_mtls"]
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/srv/certs/users.txt"
    assert len(router["access_control"]["policies"]) == 11
    path = render_profile("secure", "robot-7", certs, out_dir=tmp_path)
    assert path == tmp_path / "robot-7.json5"
    assert path.stat().st_mode & 0o077 == 0, "a file with a password is private"
    robot = read_conf(path)
    assert robot["mode"] == "client" and robot["listen"]["endpoints"] == []
    assert robot["scouting"]["gossip"]["enabled"] is False  # every message via the router
    assert robot["transport"]["link"]["tls"]["connect_certificate"] == str(
        certs.resolve() / "robot-7.crt")
    assert robot["transport"]["link"]["tls"]["connect_private_key"] == str(
        certs.resolve() / "robot-7.key")
    assert robot["transport"]["auth"]["usrpwd"] == {"user": "robot-7",
                                                    "password": "pw-of-robot-7"}
    assert "access_control" not in robot
    assert "${" not in path.read_text(), "every placeholder filled"
    with pytest.raises(DeployError, match="missing robot-10.crt"):
        check_certs(certs, ["robot-10"])


def test_secure_files_go_beside_the_certificates_by_default(certs):
    path = render_profile("secure", "world", certs)
    assert path == certs / "zenoh" / "world.json5"
    assert read_conf(path)["transport"]["auth"]["usrpwd"]["password"] == "pw-of-world"


def test_missing_certificates_are_named(tmp_path):
    d = fake_certs(tmp_path / "c", 2)
    (d / "robot-1.password").unlink()
    (d / "users.txt").unlink()
    with pytest.raises(DeployError, match=r"missing robot-1\.password; run `deploy/make-certs"):
        render_profile("secure", "robot-1", d, out_dir=tmp_path / "out")
    with pytest.raises(DeployError, match="missing users.txt"):
        render_profile("secure", "router", d, out_dir=tmp_path / "out")
    render_profile("secure", "robot-0", d, out_dir=tmp_path / "out")  # robot 0 has its files
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DeployError, match=r"missing ca.crt, world.crt, world.key, "
                                          r"world.password; run"):
        check_certs(empty, ["world"])
    with pytest.raises(DeployError, match=r" \.\.\.; run"):  # more than four: cut short
        check_certs(empty, ["world", "recorder"])


# -- the router's access control ------------------------------------------------------------

@pytest.mark.parametrize("robots", [1, 4, 9])
def test_access_control_has_a_policy_per_role_of_the_run(robots):
    acl = access_control(robots)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    roles = roles_of(robots)[1:]  # the router itself needs no rules
    assert [p["id"] for p in acl["policies"]] == roles
    assert [s["id"] for s in acl["subjects"]] == roles
    for s in acl["subjects"]:  # certificate name AND user name, both the role's
        assert s == {"id": s["id"], "cert_common_names": [s["id"]], "usernames": [s["id"]]}
    ids = [r["id"] for r in acl["rules"]]
    assert len(ids) == len(set(ids)), "rule ids are unique"
    assert len(ids) == sum(len(role_rules(r)) for r in roles)
    for p in acl["policies"]:
        assert p["subjects"] == [p["id"]]
        assert p["rules"] == [r["id"] for r in role_rules(p["id"])]
        assert all(rid.startswith(p["id"] + "/") for rid in p["rules"])
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert f"robot-{robots}" not in roles


def test_robot_k_may_publish_only_under_its_own_keys():
    rules = role_rules("robot-7")
    puts_in = [k for r in rules if "put" in r["messages"] and r["flows"] == ["ingress"]
               for k in r["key_exprs"]]
    assert sorted(puts_in) == ["swarm/*/robot/7/**", "swarm/*/world/events"]
    received = [k for r in rules if "put" in r["messages"] and r["flows"] == ["egress"]
                for k in r["key_exprs"]]
    assert sorted(received) == ["swarm/*/robot/*/busy", "swarm/*/robot/*/share/7",
                                "swarm/*/robot/7/sense"]
    world_puts = [k for r in role_rules("world") if "put" in r["messages"]
                  and r["flows"] == ["ingress"] for k in r["key_exprs"]]
    assert "swarm/*/robot/*/sense" in world_puts and "swarm/*/robot/*/cmd" not in world_puts


# -- the rules against the keys of a run ---------------------------------------------------

def allowed(role: str, message: str, flow: str, key: str) -> bool:
    """Whether the router lets `role` do `message` on `key` in direction `flow`."""
    target = zenoh.KeyExpr(key)
    return any(message in r["messages"] and flow in r["flows"]
               and any(zenoh.KeyExpr(k).includes(target) for k in r["key_exprs"])
               for r in role_rules(role))


@pytest.mark.parametrize("run_id", ["acl-test", "run_2"])
def test_each_role_may_send_what_its_process_sends_and_no_more(run_id):
    keys = Keys(run_id)
    k, j, m = 3, 5, 6
    robot = f"robot-{k}"
    # robot k's own traffic (robot_agent): cmd, shares to any peer, snapshots, status
    for key in (keys.cmd(k), keys.share(k, j), keys.map(k), keys.status(k), keys.busy(k),
                keys.events):
        assert allowed(robot, "put", "ingress", key), key
    # ...and not another robot's, nor the world's
    for key in (keys.cmd(j), keys.share(j, k), keys.map(j), keys.status(j), keys.busy(j),
                keys.sense(j), keys.truth, keys.info):
        assert not allowed(robot, "put", "ingress", key), key
    # what reaches robot k: its sense, the shares addressed to it and its peers' heartbeats
    for key in (keys.sense(k), keys.share(j, k), keys.busy(j)):
        assert allowed(robot, "put", "egress", key), key
    for key in (keys.sense(j), keys.share(j, m), keys.cmd(j), keys.truth):
        assert not allowed(robot, "put", "egress", key), key
    assert allowed(robot, "declare_subscriber", "ingress", keys.shares_to(k))
    assert not allowed(robot, "declare_subscriber", "ingress", keys.shares_to(j))
    assert allowed(robot, "query", "ingress", keys.join)
    assert allowed(robot, "query", "ingress", keys.info)
    assert not allowed(robot, "query", "ingress", keys.hold(j))
    assert allowed(robot, "liveliness_token", "ingress",
                   keys.alive(Keys.robot_alive_suffix(k)))
    assert not allowed(robot, "liveliness_token", "ingress",
                       keys.alive(Keys.robot_alive_suffix(j)))
    assert not allowed(robot, "liveliness_token", "ingress", keys.alive("world"))

    # the world: every robot's sense, the truth and events; it hears every cmd
    for key in (keys.sense(k), keys.sense(j), keys.truth, keys.events):
        assert allowed("world", "put", "ingress", key), key
    for key in (keys.cmd(k), keys.share(k, j), keys.map(k)):
        assert not allowed("world", "put", "ingress", key), key
    for key in (keys.all_cmds, keys.all_busy):
        assert allowed("world", "declare_subscriber", "ingress", key), key
    assert allowed("world", "put", "egress", keys.cmd(j))
    assert allowed("world", "put", "egress", keys.busy(j))
    assert not allowed("world", "put", "ingress", keys.busy(j))
    for key in (keys.join, keys.info):
        assert allowed("world", "declare_queryable", "ingress", key), key
    assert allowed("world", "liveliness_token", "ingress", keys.alive("world"))

    # the recorder reads everything and writes nothing but events and its tokens
    assert allowed("recorder", "declare_subscriber", "ingress", keys.everything)
    for key in (keys.sense(k), keys.cmd(j), keys.share(k, j), keys.truth, keys.map(k)):
        assert allowed("recorder", "put", "egress", key), key
        assert not allowed("recorder", "put", "ingress", key), key
    assert allowed("recorder", "put", "ingress", keys.events)
    assert allowed("recorder", "query", "ingress", keys.info)
    for suffix in ("recorder", Keys.RECORDER_ENDED):
        assert allowed("recorder", "liveliness_token", "ingress", keys.alive(suffix)), suffix
    assert not allowed("recorder", "liveliness_token", "ingress", keys.alive("world"))


def test_planned_fault_queries_are_allowed_between_their_roles_only():
    """The clock's questions of a planned fault (docs/design.md, keys): `robot/<k>/hold`
    (world -> agent k), `launcher/fault` (world -> launcher, which uses the recorder's
    config) and `recorder/receipt` (world -> recorder); the launcher's `alive/launcher`."""
    keys = Keys("acl-test")
    k, j = 3, 5
    robot = f"robot-{k}"
    assert allowed(robot, "declare_queryable", "ingress", keys.hold(k))
    assert allowed(robot, "reply", "ingress", keys.hold(k))
    assert allowed(robot, "query", "egress", keys.hold(k))
    for key in (keys.hold(j), keys.launcher_fault, keys.recorder_receipt, keys.join):
        assert not allowed(robot, "declare_queryable", "ingress", key), key
    assert not allowed(robot, "query", "egress", keys.hold(j))
    for key in (keys.hold(j), keys.launcher_fault, keys.recorder_receipt):
        assert not allowed(robot, "query", "ingress", key), key
    for key in (keys.hold(k), keys.hold(j), keys.launcher_fault, keys.recorder_receipt):
        assert allowed("world", "query", "ingress", key), key
        assert allowed("world", "reply", "egress", key), key
        assert not allowed("world", "declare_queryable", "ingress", key), key
    for key in (keys.launcher_fault, keys.recorder_receipt):
        assert allowed("recorder", "declare_queryable", "ingress", key), key
        assert allowed("recorder", "reply", "ingress", key), key
        assert allowed("recorder", "query", "egress", key), key
    assert not allowed("recorder", "declare_queryable", "ingress", keys.hold(k))
    assert not allowed("recorder", "query", "ingress", keys.hold(k))
    assert allowed("recorder", "liveliness_token", "ingress", keys.alive(Keys.LAUNCHER))
    for role in (robot, "world"):
        assert not allowed(role, "liveliness_token", "ingress", keys.alive(Keys.LAUNCHER))


def test_the_probe_of_key_rules_can_say_no():
    """Control: a key of another run prefix, or none, matches no rule."""
    assert not allowed("robot-3", "put", "ingress", "other/run/robot/3/cmd")
    assert not allowed("world", "put", "ingress", "swarm/r/robot/3/cmd")
    assert allowed("world", "put", "ingress", "swarm/r/robot/3/sense")
