"""The `swarm` command line: one click group, each module registering its commands on it.

Commands only parse options and call one function each.
"""

from swarm.cli import analysis, deploy, faults, logs, maps, processes, run  # noqa: F401 - registers them
from swarm.cli.common import cli
from swarm.cli.main import main

__all__ = ["cli", "main"]
