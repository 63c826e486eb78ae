"""`swarm bench`: what one robot-tick costs in the core (`core`), what the whole system
sustains (`system`), and how a run survives the fault of each process (`faults`, the fault
table of docs/design.md); `command` is the command itself."""

from swarm.analysis.bench.command import DEFAULT_ROBOTS, main
from swarm.analysis.bench.core import core_bench, core_table
from swarm.analysis.bench.faults import ITERATIONS as FAULT_ITERATIONS
from swarm.analysis.bench.faults import ROBOTS as FAULT_ROBOTS
from swarm.analysis.bench.faults import (
    FaultTableError,
    fault_bench,
    fault_table,
    faults_main,
    table_span,
    write_fault_table,
)
from swarm.analysis.bench.report import story_table, system_table
from swarm.analysis.bench.system import (
    bench_settings,
    bench_world,
    cpu_ratio,
    harness_run,
    system_bench,
    system_run,
)
from swarm.analysis.bench.targets import (
    TARGETS,
    Target,
    judge,
    row_verdicts,
    targets,
    targets_table,
)

__all__ = ["DEFAULT_ROBOTS", "FAULT_ITERATIONS", "FAULT_ROBOTS", "TARGETS", "FaultTableError",
           "Target",
           "bench_settings", "bench_world", "core_bench", "core_table", "cpu_ratio",
           "fault_bench", "fault_table", "faults_main", "harness_run", "judge", "main",
           "row_verdicts", "story_table", "system_bench", "system_run", "system_table",
           "table_span", "targets", "targets_table", "write_fault_table"]
