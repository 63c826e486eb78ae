"""`swarm bench`: the core timings and the system runs, as tables and as JSON with `--json`."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from swarm.analysis.bench.core import core_bench, core_table
from swarm.analysis.bench.report import story_table, system_table
from swarm.analysis.bench.system import system_bench
from swarm.analysis.bench.targets import row_verdicts, targets, targets_table

DEFAULT_ROBOTS = (1, 3, 5, 10, 20)


def main(*, core: bool = True, system: bool = True, robots: Sequence[int] = DEFAULT_ROBOTS,
         iterations: int = 1000, repeat: int = 200, seed: int = 0, out: Path | None = None,
         json_path: Path | None = None, timeout: float | None = None,
         zenoh_config: str | None = None, progress: bool = True) -> int:
    """`swarm bench`: print the tables; 0 unless a system run failed."""
    result: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform()},
        "seed": seed,
        "zenoh_config": zenoh_config,
    }
    code = 0
    if core:
        result["core"] = core_bench(repeat=repeat, seed=seed)
        print(core_table(result["core"]), flush=True)
    if system:
        root = out or Path("runs") / f"bench-{time.strftime('%Y%m%d-%H%M%S')}"
        rows = system_bench(robots, iterations, root, seed=seed, timeout=timeout,
                            zenoh_config=zenoh_config, progress=progress)
        result["system"] = rows
        result["targets"] = targets(rows)
        row_verdicts(rows, result["targets"])
        if core:
            print()
        print(story_table(rows))
        print()
        print(targets_table(result["targets"]))
        print()
        print(system_table(rows))
        print(f"\nruns: {root}")
        for r in rows:
            if r["exit_code"] != 0:
                print(f"swarm bench: the run with {r['robots']} robots failed "
                      f"(exit {r['exit_code']}{'; ' + r['error'] if r['error'] else ''}); "
                      f"see {r['out']}/logs/", file=sys.stderr)
                code = 1
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=1))
        print(f"figures: {json_path}")
    return code
