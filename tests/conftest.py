"""Shared fixtures: real `swarm run` invocations (real processes over Zenoh on loopback)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", str(ROOT / ".hypothesis"))


def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm", *args]


def run_swarm(out: Path, *args: str, timeout: float = 240) -> dict:
    """`swarm run ... --out OUT --quiet`; returns summary.json (asserts a clean exit)."""
    proc = subprocess.run(swarm_cmd("run", "--out", str(out), "--quiet", *args),
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert proc.returncode == 0, f"swarm run failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return json.loads((out / "summary.json").read_text())


def wait_listening(endpoint: str, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until something accepts TCP connections on `endpoint` (tcp/host:port), which `proc`
    is to open; the deadline only ends a hung test."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, f"{proc.args} ended before {endpoint} listened"
        assert time.monotonic() < deadline, f"nothing listens on {endpoint}"
        try:
            with socket.create_connection((host, int(port)), timeout=1.0):
                return
        except OSError:
            time.sleep(0.05)


@pytest.fixture(scope="session")
def swarm_run(tmp_path_factory):
    """Run `swarm run` once per distinct argument list in this test session."""
    cache: dict[tuple[str, ...], tuple[Path, dict]] = {}

    def go(*args: str) -> tuple[Path, dict]:
        if args not in cache:
            out = tmp_path_factory.mktemp("run")
            cache[args] = (out, run_swarm(out, *args))
        return cache[args]

    return go


# -- markers ------------------------------------------------------------------------------

KINDS = ("unit", "sim", "proc", "net")  # pyproject.toml: what a test needs to run


def pytest_collection_modifyitems(config, items):
    """Every test says what it needs with exactly one of KINDS, its own or its module's
    (`-m unit` must select only the pure tests, `-m "not net"` every test off the network):
    a test with none, or with two (a module's `pytestmark` and a decorator of another
    kind), stops the session, naming it."""
    wrong = []
    for item in items:
        kinds = sorted({m.name for m in item.iter_markers() if m.name in KINDS})
        if len(kinds) != 1:
            wrong.append(f"{item.nodeid}: {', '.join(kinds) or 'no kind marker'}")
    if wrong:
        raise pytest.UsageError("each test needs exactly one of the markers "
                                f"{', '.join(KINDS)}:\n  " + "\n  ".join(wrong))
