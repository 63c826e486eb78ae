"""Import boundaries (DESIGN section 2): the pure core loads no zenoh, pymunk or click, and a
robot agent never loads pymunk. Checked in a fresh interpreter, like click's test_imports."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.unit

CORE = ("swarm", "swarm.core.maps", "swarm.core.ias", "swarm.core.integration", "swarm.core.codec",
        "swarm.core.messages", "swarm.core.metrics", "swarm.core.robot", "swarm.runlog.summary", "swarm.core.world")

PROBE = """
import json, sys
{imports}
roots = {{name.split(".")[0] for name in sys.modules}}
print(json.dumps(sorted(roots)))
"""


def loaded_roots(*modules: str) -> set[str]:
    code = PROBE.format(imports="\n".join(f"import {m}" for m in modules))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    return set(json.loads(out.stdout))


@pytest.fixture(scope="module")
def core_roots() -> set[str]:
    return loaded_roots(*CORE)


@pytest.mark.parametrize("forbidden", ["zenoh", "pymunk", "click"])
def test_core_loads_no_process_libraries(core_roots, forbidden):
    assert "swarm" in core_roots and "numpy" in core_roots  # the probe did import the core
    assert forbidden not in core_roots


def test_robot_agent_loads_no_physics():
    roots = loaded_roots("robot_agent.agent")
    assert "zenoh" in roots  # the probe reached the process layer
    assert "pymunk" not in roots
    assert "world_server" not in roots


def test_the_probe_sees_a_forbidden_import():
    """Control: importing the world server does load pymunk."""
    assert "pymunk" in loaded_roots("world_server.sim")
