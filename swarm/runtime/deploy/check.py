"""`swarm deploy check`: what an inventory needs, tried without starting anything: each host
resolves, its SSH port answers, a BatchMode login works and finds the host's Python with
swarm-map, the router's port is free on its host, and the secure profile's certificates
are signed by the run's CA, unexpired and name the address the router is dialled at."""

from __future__ import annotations

import shlex
import shutil
import socket
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from swarm.runtime.deploy.commands import ssh_argv
from swarm.runtime.deploy.inventory import Host, Inventory

Runner = Callable[[list[str]], subprocess.CompletedProcess]
CONNECT_TIMEOUT_S = 5.0  # [s] for a host's SSH port to answer


@dataclass(frozen=True)
class Finding:
    """One check: what it looked at, and whether it passed."""

    where: str  # a host's name, or "certs"
    what: str
    ok: bool

    def line(self) -> str:
        return f"{'ok  ' if self.ok else 'FAIL'}  {self.where:<12} {self.what}"


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)


def _resolve(name: str, port: int) -> tuple[list[str], str]:
    try:
        infos = socket.getaddrinfo(name, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        return [], str(exc)
    return sorted({str(i[4][0]) for i in infos}), ""


def _port_answers(addresses: list[str], port: int) -> str:
    """'' when some address accepts a TCP connection on `port`, else why not."""
    why = "no address"
    for a in addresses:
        try:
            with socket.create_connection((a, port), timeout=CONNECT_TIMEOUT_S):
                return ""
        except OSError as exc:
            why = f"{a}:{port}: {exc.strerror or exc}"
    return why


def _remote_script(host: Host, router_port: int | None) -> str:
    """Prints `ssh-ok`, then `python-ok VERSION` (or the import error), then, on the
    router's host, `port-free` or `port-busy ERROR`."""
    py = shlex.quote(host.python)
    probe = ("import swarm, importlib.metadata as m; "
             "print('python-ok', m.version('swarm-map'))")
    script = f"echo ssh-ok; {py} -c {shlex.quote(probe)} 2>&1 | tail -n 1"
    if router_port is not None:
        bind = ("import socket; s = socket.socket(); "
                "s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n"
                f"try:\n    s.bind(('0.0.0.0', {router_port})); print('port-free')\n"
                "except OSError as e:\n    print('port-busy', e)")
        script += f"; {py} -c {shlex.quote(bind)} 2>&1 | tail -n 1"
    return script


def check_host(inv: Inventory, host: Host, runner: Runner = _run) -> list[Finding]:
    """What can be known about `host` from here, without starting anything on it."""
    out: list[Finding] = []
    addrs, why = _resolve(host.ssh_host, host.ssh_port)
    if not addrs:
        return [Finding(host.name, f"{host.ssh_host} does not resolve: {why}", False)]
    out.append(Finding(host.name, f"{host.ssh_host} resolves to {', '.join(addrs)}", True))
    if host.ssh_address and host.address != host.ssh_address:
        dialled, why = _resolve(host.address, 0)
        out.append(Finding(host.name, f"address {host.address} (what the other hosts dial) "
                           + (f"resolves here to {', '.join(dialled)}" if dialled
                              else f"does not resolve here: {why}"), bool(dialled)))
    closed = _port_answers(addrs, host.ssh_port)
    if closed:
        out.append(Finding(host.name, f"ssh port {host.ssh_port} does not answer ({closed})",
                           False))
        return out
    is_router = "router" in host.roles
    proc = runner(ssh_argv(host, _remote_script(host, inv.port if is_router else None)))
    lines = proc.stdout.splitlines()
    if not lines or lines[0] != "ssh-ok":
        said = (proc.stderr or proc.stdout).strip().splitlines()
        out.append(Finding(host.name, f"ssh {host.target} (BatchMode) failed, exit "
                           f"{proc.returncode}: {said[-1] if said else 'no output'}", False))
        return out
    out.append(Finding(host.name, f"ssh {host.target} logs in without a prompt", True))
    py = lines[1] if len(lines) > 1 else "no output"
    out.append(Finding(host.name, f"{host.python}: swarm-map {py.split()[1]}"
                       if py.startswith("python-ok ") else
                       f"{host.python} cannot import swarm: {py}", py.startswith("python-ok ")))
    if is_router:
        port = lines[2] if len(lines) > 2 else "no output"
        out.append(Finding(host.name, f"router port {inv.port} is free" if port == "port-free"
                           else f"router port {inv.port} cannot be bound: {port}",
                           port == "port-free"))
    return out


def _openssl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, timeout=30)


def check_certs_valid(inv: Inventory) -> list[Finding]:
    """The secure profile's certificates: each role's signed by ca.crt and unexpired, the
    router's naming the address the other hosts dial it at."""
    if inv.profile != "secure" or inv.certs is None:
        return []
    if shutil.which("openssl") is None:
        return [Finding("certs", "openssl is not installed: certificates not verified", False)]
    d: Path = inv.certs
    out: list[Finding] = []
    for name in [p for h in inv.hosts for p in h.processes]:
        crt = d / f"{name}.crt"
        proc = _openssl("verify", "-CAfile", str(d / "ca.crt"), str(crt))
        fresh = _openssl("x509", "-noout", "-checkend", "0", "-in", str(crt))
        ok = proc.returncode == 0 and fresh.returncode == 0
        said = (proc.stderr or proc.stdout).strip().splitlines()
        why = "expired" if fresh.returncode else (said[-1] if said else "openssl verify failed")
        out.append(Finding("certs", f"{crt}: " + ("signed by ca.crt, unexpired" if ok
                                                  else f"not valid: {why}"), ok))
    router = inv.router.address
    san = _openssl("x509", "-noout", "-ext", "subjectAltName", "-in", str(d / "router.crt"))
    names = {n.split(":", 1)[-1].strip() for n in san.stdout.replace("\n", ",").split(",")
             if ":" in n}
    out.append(Finding("certs", f"router.crt names {router}" if router in names else
                       f"router.crt does not name {router} (it names {', '.join(sorted(names))}); "
                       f"run deploy/make-certs.sh again with {router}", router in names))
    return out


def check_inventory(inv: Inventory, runner: Runner = _run) -> list[Finding]:
    """Every check of `swarm deploy check`, hosts in inventory order, then certificates."""
    out: list[Finding] = []
    for h in inv.hosts:
        if h.processes:
            out += check_host(inv, h, runner)
    return out + check_certs_valid(inv)
