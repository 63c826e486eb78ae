"""`swarm replay RUN --ros2`: a logged run republished onto Zenoh with a bridge beside it.

The republisher (`swarm.runtime.republish`) puts the log's wire messages under a new run
id at the chosen speed; a `swarm ros2 bridge` process on the same router turns them into
ROS 2 topics as it would for a live run. The republishing starts once the bridge has
subscribed (its liveliness token), so it sees the run's info and first tick.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable

from swarm.core.keys import Keys
from swarm.ros2.bridge import ALIVE
from swarm.runlog.reader import RunLog

BRIDGE_START_S = 60.0


def replay_to_ros2(log_: RunLog, run_id: str, bridge_flags: list[str], *,
                   connect: str | None = None, listen: str | None = None,
                   zenoh_config: str | None = None, speed: float = 1.0,
                   progress: bool = True, announce: Callable[[str], None] | None = None):
    """Republish `log_` as run `run_id` with a bridge given `bridge_flags`; the
    `RepublishReport`. The bridge's warnings go to this process's stderr."""
    from swarm.runtime.republish import republish_run, start_router, stop_router
    from swarm.runtime.transport.config import zenoh_config as make_config
    from swarm.runtime.transport.presence import Presence
    from swarm.runtime.transport.session import open_session

    router = None
    endpoint = connect
    if endpoint is None:
        router, endpoint = start_router(listen)
        if announce is not None:
            announce(f"router: {endpoint} (connect rmw_zenoh's router or RViz's session here)")
    cmd = [sys.executable, "-m", "swarm", "ros2", "bridge", "--run-id", run_id, "--connect",
           endpoint, *(["--zenoh-config", zenoh_config] if zenoh_config else []), *bridge_flags]
    bridge = None
    try:
        bridge = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  start_new_session=True)
        conf = make_config(mode="peer", connect=[endpoint], config_file=zenoh_config)
        with open_session(conf) as z, Presence(z, Keys(run_id).prefix) as presence:
            if not presence.wait_for(ALIVE, BRIDGE_START_S):
                raise RuntimeError(f"the ROS 2 bridge did not start within {BRIDGE_START_S:.0f} s")
        return republish_run(log_, run_id, connect=endpoint, zenoh_config=zenoh_config,
                             speed=speed, progress=progress, announce=announce)
    finally:
        if bridge is not None:
            stop_router(bridge)  # SIGINT, then SIGKILL after 5 s: any child of ours
        if router is not None:
            stop_router(router)
