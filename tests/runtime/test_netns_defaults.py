"""A run across hosts with no --zenoh-config at all: processes that dial a router on another
host take the `lan` profile by themselves, and a TLS router without certificates is refused
at once, naming the flag that fixes it. Network namespaces as in test_netns.py; needs root.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.runtime.test_netns import BASE, NetRun, figures, lab, settings_of

pytestmark = pytest.mark.net
__all__ = ["lab"]  # the lab of hosts, shared with test_netns


class NoConfigRun(NetRun):
    """Every process started with --connect alone, as a user on a new machine would."""

    def config(self, role: str) -> list[str]:
        return []


def test_a_remote_router_and_no_config_runs_as_on_one_host(lab, tmp_path, swarm_run):
    _, local = swarm_run(*BASE)
    run = NoConfigRun(lab, tmp_path, "netns-noconf", 7449, settings_of(BASE), {})
    run.start()
    summary = run.finish()
    assert summary["iterations"] == 260
    assert all(r["alive"] and r["deaths"] == 0 for r in summary["robots"].values())
    assert sum(r["integrations"] for r in summary["robots"].values()) > 0
    assert figures(summary) == figures(local)
    for name in ("robot-0", "robot-2", "world", "recorder"):
        said = [line for line in run.log(name).splitlines() if "using the lan profile" in line]
        assert len(said) == 1, f"{name} did not say it took the lan profile: {run.log(name)}"


def test_a_tls_router_without_certificates_is_refused_naming_the_flag(lab):
    # nothing listens on srv:7450: the refusal (exit 2, naming the flag) comes before any
    # dialling; communicate's timeout only ends a hung agent
    proc = lab.run("h1", [sys.executable, "-m", "swarm", "agent", "--connect",
                          f"tls/{lab.hosts['srv'].address}:7450", "--run-id", "r", "--id", "0"],
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert "--zenoh-config" in err and "secure" in err
