"""The `swarm` console script."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from swarm.cli.common import cli


def main() -> None:
    # numpy's OpenBLAS starts a thread pool per process at import, which costs CPU and
    # competes for the cores; nothing here gains from it. A value the user set wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    profile_dir = os.environ.get("SWARM_PROFILE_DIR")
    if profile_dir:  # developers: a cProfile dump per process (`python -m pstats FILE`)
        import cProfile

        name = "-".join(a.lstrip("-") for a in sys.argv[1:4]).replace("/", "_")
        Path(profile_dir).mkdir(parents=True, exist_ok=True)
        # SWARM_PROFILE_CLOCK=cpu: the main thread's CPU time, which on a busy machine
        # is what a function costs (wall time there also counts waiting for a core)
        clock = time.thread_time if os.environ.get("SWARM_PROFILE_CLOCK") == "cpu" \
            else time.perf_counter
        profiler = cProfile.Profile(clock)
        try:
            profiler.runcall(cli, auto_envvar_prefix="SWARM", standalone_mode=False)
        finally:
            profiler.dump_stats(str(Path(profile_dir) / f"{name}-{os.getpid()}.prof"))
        return
    cli(auto_envvar_prefix="SWARM")
