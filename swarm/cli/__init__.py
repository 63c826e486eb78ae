"""The `swarm` command line: one click group, each module registering its commands on it.

Commands only parse options and call one function each.
"""

from swarm.cli import (  # noqa: F401 - registers them
    analysis,
    chaos,
    check,
    deploy,
    fuzz,
    logs,
    maps,
    processes,
    ros2,
    run,
)
from swarm.cli.common import cli
from swarm.cli.main import main

__all__ = ["cli", "main"]
