"""`swarm bench`: what one robot-tick costs in the core (`core`), and what the whole system
sustains (`system`); `command` is the command itself."""

from swarm.analysis.bench.command import DEFAULT_ROBOTS, main
from swarm.analysis.bench.core import core_bench, core_table
from swarm.analysis.bench.system import (
    cpu_ratio,
    harness_run,
    system_bench,
    system_run,
    targets,
    targets_table,
)

__all__ = ["DEFAULT_ROBOTS", "core_bench", "core_table", "cpu_ratio", "harness_run", "main",
           "system_bench", "system_run", "targets", "targets_table"]
