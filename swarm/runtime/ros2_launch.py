"""What `swarm run --ros2-sim` gives its children: the world's and each agent's flags
(the commands themselves are `swarm.cli.ros2_robot`'s)."""

from __future__ import annotations

from pathlib import Path

SIM_MODES = ("sync", "free")


def world_args(sim: str | None) -> list[str]:
    """`swarm run --ros2-sim`'s flags for its world."""
    return [] if sim is None else ["--ros2-sim", sim, "--cmd-vel-stamped"]


def agent_args(sim: str | None, k: int, config: Path) -> list[str]:
    """`swarm run --ros2-sim`'s flags for agent k."""
    if sim is None:
        return []
    return ["--ros2-robot", f"/robot_{k}", "--config", str(config), "--cmd-vel-stamped",
            *(["--lockstep"] if sim == "sync" else [])]
