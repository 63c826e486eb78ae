"""Several machines on one box: network namespaces joined by veth pairs and a bridge.

Each host is a namespace with its own loopback and one `eth0` whose veth peer sits on a
bridge in a namespace of its own, so hosts reach each other only over that (virtual)
cable, and `cut(host)` / `mend(host)` pull it out and plug it back. Addresses are
10.231.0.0/24 inside namespaces this module creates; nothing touches the host's network.
Everything is removed by `close()` (the fixtures' finalizers).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

SUBNET = "10.231.0"


def netns_unavailable() -> str | None:
    """Why namespaces cannot be used here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root (run `make test` as root)"
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed; `make deploy-deps` installs it"
    probe = f"swprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` does not work here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def ip(*args: str) -> None:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")


@dataclass
class Host:
    name: str
    ns: str
    address: str


class Lab:
    """A bridge and hosts; `run` starts a process inside a host; `close` removes it all."""

    def __init__(self, tag: str = ""):
        self.tag = tag or str(os.getpid())
        self.bridge = f"sw{self.tag}-br"
        self.hosts: dict[str, Host] = {}
        self.procs: list[subprocess.Popen] = []
        ip("netns", "add", self.bridge)
        try:
            ip("-n", self.bridge, "link", "add", "br0", "type", "bridge")
            ip("-n", self.bridge, "link", "set", "br0", "up")
        except Exception:
            self.close()
            raise

    def add(self, name: str) -> Host:
        n = len(self.hosts) + 1
        host = Host(name, f"sw{self.tag}-{name}", f"{SUBNET}.{n}")
        ip("netns", "add", host.ns)
        self.hosts[name] = host
        port = f"v{n}"
        ip("-n", self.bridge, "link", "add", port, "type", "veth", "peer", "name", "eth0",
           "netns", host.ns)
        ip("-n", self.bridge, "link", "set", port, "master", "br0")
        ip("-n", self.bridge, "link", "set", port, "up")
        ip("-n", host.ns, "addr", "add", f"{host.address}/24", "dev", "eth0")
        ip("-n", host.ns, "link", "set", "lo", "up")
        ip("-n", host.ns, "link", "set", "eth0", "up")
        return host

    def cut(self, name: str) -> None:
        """Pull the host's cable: its eth0 goes down."""
        ip("-n", self.hosts[name].ns, "link", "set", "eth0", "down")

    def mend(self, name: str) -> None:
        ip("-n", self.hosts[name].ns, "link", "set", "eth0", "up")

    def argv(self, name: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.hosts[name].ns, *argv]

    def run(self, name: str, argv: list[str], log: Path | None = None,
            **kw) -> subprocess.Popen:
        """Start `argv` inside host `name` (ip netns exec execs it: the pid is the process's)."""
        out = open(log, "ab") if log is not None else subprocess.DEVNULL
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        kw.setdefault("stdout", out)
        kw.setdefault("stderr", subprocess.STDOUT)
        proc = subprocess.Popen(self.argv(name, argv), stdin=subprocess.DEVNULL, env=env,
                                start_new_session=True, **kw)
        self.procs.append(proc)
        return proc

    def swarm(self, name: str, args: list[str], log: Path | None = None,
              **kw) -> subprocess.Popen:
        return self.run(name, [sys.executable, "-m", "swarm", *args], log, **kw)

    def stop(self, procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
        """SIGINT, then SIGKILL what has not ended after `timeout` [s]."""
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for p in procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def close(self) -> None:
        """Stop every process started here, then delete the namespaces."""
        self.stop(self.procs, 5.0)
        for host in [*self.hosts.values(), Host("bridge", self.bridge, "")]:
            pids = subprocess.run(["ip", "netns", "pids", host.ns], capture_output=True,
                                  text=True).stdout.split()
            for pid in pids:  # only processes inside namespaces this lab made
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            subprocess.run(["ip", "netns", "del", host.ns], capture_output=True)
        self.hosts.clear()


def probe(connect: str, run_id: str, config: str | None = None, every: int = 10) -> None:
    """Inside a namespace: print one JSON line per run event and per `every` ticks, each with
    the wall time (namespaces share the clock), until the world's end event or SIGINT."""
    import json

    from swarm.core.keys import Keys
    from swarm.core.messages import Event, Truth
    from swarm.runtime.transport.config import zenoh_config
    from swarm.runtime.transport.mailbox import Mailbox
    from swarm.runtime.transport.session import StopFlag, open_session

    keys = Keys(run_id)
    stop = StopFlag()
    conf = zenoh_config(mode="client", connect=[connect], config_file=config,
                        connect_timeout_ms=-1)
    with open_session(conf) as z, Mailbox(z, [keys.events, keys.truth]) as box:
        print(json.dumps({"ready": True, "wall": time.time()}), flush=True)
        while not stop.is_set():
            item = box.get(0.2)
            if item is None:
                continue
            key, payload = item
            if key == keys.truth:
                t = Truth.decode(payload).t
                if t % every == 0:
                    print(json.dumps({"tick": t, "wall": time.time()}), flush=True)
                continue
            ev = Event.decode(payload)
            print(json.dumps({"event": ev.kind, "robot": ev.robot, "t": ev.t,
                              "source": ev.source, "wall": time.time()}), flush=True)
            if ev.source == "world" and ev.kind in ("end", "stopped"):
                break


MAKE_CERTS = Path(__file__).resolve().parents[1] / "deploy" / "make-certs.sh"


def make_certs(out: Path, robots: int, *addresses: str) -> Path:
    """deploy/make-certs.sh into `out`: CA, a certificate per role, passwords."""
    proc = subprocess.run(["sh", str(MAKE_CERTS), "-o", str(out), "-n", str(robots),
                           *addresses], capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"make-certs.sh failed: {proc.stderr}")
    return out
