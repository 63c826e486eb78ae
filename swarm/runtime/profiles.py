"""Zenoh configuration profiles of a deployment, one file per process role.

Three profiles, the files in `deploy/`: `local` (every process on one machine, over
loopback), `lan` (peers that listen on every interface, so that shares flow robot to robot
across hosts) and `secure` (clients behind the router over TLS with mutual certificates and
user/password, and the router's access control keeping robot K to its own keys).
`render_profile` turns a profile into the config file of one role: `router`, `world`,
`recorder` or `robot-K` (the secure files differ per role: certificate, password, and the
router's rules for every robot). The templates are JSON with full-line `//` comments, which
is valid JSON5 for Zenoh and plain JSON for us once the comments are dropped.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from swarm.core.keys import Keys
from swarm.core.settings import MAX_ROBOTS

PROFILES = ("local", "lan", "secure")
SERVER_ROLES = ("router", "world", "recorder")
DEPLOY_DIR = Path(__file__).resolve().parents[2] / "deploy"
_ROBOT_ROLE = re.compile(r"^robot-(\d+)$")


class DeployError(ValueError):
    """A bad profile, role, inventory or certificate directory; the message names it."""


# --- roles -------------------------------------------------------------------------------


def check_role(role: str) -> str:
    """`router`, `world`, `recorder` or `robot-K`."""
    if role in SERVER_ROLES or _ROBOT_ROLE.match(role):
        return role
    raise DeployError(f"role {role!r}: expected router, world, recorder or robot-K")


def roles_of(robots: int) -> list[str]:
    """Every role of a run with `robots` robots, servers first."""
    return [*SERVER_ROLES, *(f"robot-{k}" for k in range(robots))]


# --- profiles ----------------------------------------------------------------------------


def _read_template(path: Path) -> dict[str, Any]:
    """A profile file: JSON with full-line `//` comments (valid JSON5, read without json5)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DeployError(f"profile file {path} is missing (is this a checkout of swarm-map "
                          "with its deploy/ folder?)") from None
    body = "\n".join("" if line.lstrip().startswith("//") else line
                     for line in text.splitlines())
    try:
        data = json.loads(body)
    except json.JSONDecodeError as exc:
        raise DeployError(f"{path}: not JSON with // comments: {exc}") from None
    if not isinstance(data, dict):
        raise DeployError(f"{path}: expected an object at the top")
    return data


def _substitute(value: Any, subs: Mapping[str, str]) -> Any:
    if isinstance(value, str):
        for name, text in subs.items():
            value = value.replace("${" + name + "}", text)
        return value
    if isinstance(value, list):
        return [_substitute(v, subs) for v in value]
    if isinstance(value, dict):
        return {k: _substitute(v, subs) for k, v in value.items()}
    return value


def merge_config(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """`extra` laid over `base`, objects merged key by key (the inventory's [zenoh] table)."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = merge_config(out[key], value)
        else:
            out[key] = value
    return out


def _rule(rid: str, messages: Sequence[str], flows: Sequence[str],
          keys: Sequence[str]) -> dict[str, Any]:
    return {"id": rid, "messages": list(messages), "flows": list(flows), "permission": "allow",
            "key_exprs": list(keys)}


def role_rules(role: str) -> list[dict[str, Any]]:
    """What one role may do through the router (docs/design.md, key expressions), in any run.

    Ingress is what the role sends to the router, egress what the router forwards to it.
    Keys are `swarm/*/...`, so one router config serves every run id.
    """
    keys = Keys.every_run()
    # the subscriptions that take other roles' messages with a wildcard: the recorder's
    # `**`, the world's `robot/*/cmd` and `robot/*/busy`, each robot's `robot/*/share/<k>`.
    # A role is told of these (subscription declarations only, no data) so that its
    # declared publishers know someone listens; the router checks a declaration against a
    # rule by inclusion.
    wide = [keys.everything, keys.all_cmds, keys.all_shares, keys.all_busy]

    def presence(rid: str, *own: str) -> list[dict[str, Any]]:
        return [_rule(f"{rid}/alive-own", ["liveliness_token"], ["ingress"],
                      [keys.alive(o) for o in own]),
                _rule(f"{rid}/alive-watch", ["declare_liveliness_subscriber",
                                              "liveliness_query"], ["ingress"],
                      [keys.alive("**")]),
                _rule(f"{rid}/alive-see", ["liveliness_token", "reply"], ["egress"],
                      [keys.alive("**")])]

    m = _ROBOT_ROLE.match(role)
    if m:
        k = int(m.group(1))
        inbound = [keys.sense(k), keys.shares_to(k), keys.all_busy]  # busy: peers' heartbeats
        hold = keys.hold(k)
        mine = [keys.robot_keys(k), keys.events]
        asked = [keys.join, keys.info, keys.progress]
        return [
            _rule(f"{role}/publish", ["put"], ["ingress"], mine),
            # who listens to what it may publish (declared publishers send only then)
            _rule(f"{role}/listeners", ["declare_subscriber"], ["egress"], mine + wide),
            _rule(f"{role}/subscribe", ["declare_subscriber"], ["ingress"], inbound),
            _rule(f"{role}/receive", ["put"], ["egress"], inbound),
            # join, the world's tick before a resync (`world/info`), and where the tick
            # stands before it gives up on a share (`world/progress`)
            _rule(f"{role}/join", ["query"], ["ingress"], asked),
            _rule(f"{role}/join-reply", ["reply"], ["egress"], asked),
            # a planned fault's hold: the world asks, robot k alone answers
            _rule(f"{role}/hold", ["declare_queryable", "reply"], ["ingress"], [hold]),
            _rule(f"{role}/hold-asked", ["query"], ["egress"], [hold]),
            *presence(role, Keys.robot_alive_suffix(k)),
        ]
    if role == "world":
        # `world/info` is put as well as served: a short run can end before a query
        out_keys = [keys.all_sense, keys.truth, keys.events, keys.info]
        in_keys = [keys.all_cmds, keys.all_busy]
        queries = [keys.join, keys.info, keys.progress]
        # what the clock asks when it holds a tick for a planned fault
        asks = [keys.all_holds, keys.launcher_fault, keys.recorder_receipt]
        return [
            _rule("world/publish", ["put"], ["ingress"], out_keys),
            _rule("world/listeners", ["declare_subscriber"], ["egress"], out_keys + wide[:1]),
            _rule("world/subscribe", ["declare_subscriber"], ["ingress"], in_keys),
            _rule("world/receive", ["put"], ["egress"], in_keys),
            _rule("world/serve", ["declare_queryable", "reply"], ["ingress"], queries),
            _rule("world/queries", ["query"], ["egress"], queries),
            _rule("world/ask", ["query"], ["ingress"], asks),
            _rule("world/answers", ["reply"], ["egress"], asks),
            *presence("world", "world"),
        ]
    if role == "recorder":  # also the view of `swarm run`'s launcher and of operators
        # the world's questions to the recorder and to `swarm run`'s launcher
        served = [keys.recorder_receipt, keys.launcher_fault]
        return [
            _rule("recorder/subscribe", ["declare_subscriber"], ["ingress"], [keys.everything]),
            _rule("recorder/receive", ["put"], ["egress"], [keys.everything]),
            _rule("recorder/info", ["query"], ["ingress"], [keys.info]),
            _rule("recorder/info-reply", ["reply"], ["egress"], [keys.info]),
            _rule("recorder/events", ["put"], ["ingress"], [keys.events]),
            _rule("recorder/listeners", ["declare_subscriber"], ["egress"],
                  [keys.events, wide[0]]),
            _rule("recorder/serve", ["declare_queryable", "reply"], ["ingress"], served),
            _rule("recorder/asked", ["query"], ["egress"], served),
            *presence("recorder", "recorder", Keys.RECORDER_ENDED, Keys.LAUNCHER),
        ]
    raise DeployError(f"role {role!r} has no access rules (the router has none to obey)")


def access_control(robots: int) -> dict[str, Any]:
    """The router's access control: deny by default, each role allowed its own keys.

    A subject is the role's certificate common name AND its user name (both must match), so
    a stolen password without the certificate, or the reverse, is worth nothing.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in roles_of(robots)[1:]:
        mine = role_rules(role)
        rules += mine
        subjects.append({"id": role, "cert_common_names": [role], "usernames": [role]})
        policies.append({"id": role, "rules": [r["id"] for r in mine], "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def profile_template(profile: str, role: str) -> Path:
    """The file in `deploy/` that `role` of `profile` is made from."""
    if profile not in PROFILES:
        raise DeployError(f"profile {profile!r}: expected one of {', '.join(PROFILES)}")
    check_role(role)
    if profile == "secure":
        return DEPLOY_DIR / "secure" / ("router.json5" if role == "router" else "client.json5")
    return DEPLOY_DIR / f"{profile}.json5"


def profile_mode(profile: str, role: str) -> str | None:
    """The `--mode` a process of this role must be started with (None: the default peer)."""
    return "client" if profile == "secure" and role != "router" else None


def endpoint_protocol(profile: str) -> str:
    return "tls" if profile == "secure" else "tcp"


def check_certs(certs_dir: str | Path | None, roles: Sequence[str]) -> Path:
    """The certificate directory holds what these roles need, or DeployError says what not."""
    if certs_dir is None:
        raise DeployError("the secure profile needs a certificate directory: make one with "
                          "`deploy/make-certs.sh -o deploy/certs -n ROBOTS ROUTER-ADDRESS`")
    d = Path(certs_dir)
    need = ["ca.crt"]
    for role in roles:
        need += [f"{role}.crt", f"{role}.key"]
        need += ["users.txt"] if role == "router" else [f"{role}.password"]
    missing = [n for n in need if not (d / n).is_file()]
    if missing:
        raise DeployError(f"certificate directory {d}: missing {', '.join(missing[:4])}"
                          f"{' ...' if len(missing) > 4 else ''}; run `deploy/make-certs.sh "
                          f"-o {d} -n ROBOTS ADDRESS...` (it keeps what exists)")
    return d


def render_profile(profile: str, role: str, certs_dir: str | Path | None = None, *,
                   out_dir: str | Path | None = None, robots: int = MAX_ROBOTS,
                   certs_at: str | None = None, extra: Mapping[str, Any] | None = None) -> Path:
    """Write the Zenoh config of `role` under `profile`; returns its path.

    Args:
        profile: local, lan or secure.
        role: router, world, recorder or robot-K.
        certs_dir: the output of deploy/make-certs.sh (secure only): passwords are read here.
        out_dir: where `<role>.json5` goes [certs_dir/zenoh, else runs/zenoh].
        robots: robots the router's access control has rules for (secure router only).
        certs_at: the certificate directory as the process will see it (on another host),
            written into the file instead of `certs_dir`.
        extra: config laid over the profile (e.g. {"transport": {"link": {"tx":
            {"lease": 1000}}}}); the command line's flags still override the file.
    """
    conf = _read_template(profile_template(profile, role))
    if profile == "secure":
        d = check_certs(certs_dir, [role])
        password = "" if role == "router" else (d / f"{role}.password").read_text().strip()
        place = certs_at if certs_at is not None else str(d.resolve())
        conf = _substitute(conf, {"CERTS": place, "ROLE": role, "PASSWORD": password})
        if role == "router":
            conf["access_control"] = access_control(robots)
    if extra:
        conf = merge_config(conf, extra)
    where = Path(out_dir) if out_dir is not None else (
        Path(certs_dir) / "zenoh" if certs_dir is not None else Path("runs") / "zenoh")
    where.mkdir(parents=True, exist_ok=True)
    path = where / f"{role}.json5"
    text = (f"// {role} of profile '{profile}', written by swarm.runtime.profiles.render_profile from "
            f"{profile_template(profile, role).name}; make it anew rather than edit it.\n"
            + json.dumps(conf, indent=2) + "\n")
    path.touch(mode=0o600)  # it may hold a password
    path.chmod(0o600)
    path.write_text(text)
    return path
