"""The checkpoint of an agent on a ROS 2 robot: its brain and what the agent itself keeps.

One file, written atomically: a header line `swarm-ros2-agent <json>` with the agent's own
state (the iterations its brain has run, its tick map `swarm.ros2.ticks.Ticks`, and
Algorithm 1's schedule, which such an agent keeps itself), then the brain's checkpoint
(`RobotBrain.checkpoint_into`). A resumed agent thus goes on counting iterations and
ticks where the checkpoint left them, and shares on the schedule it had.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path

from swarm.core.robot import RobotBrain
from swarm.ros2.ticks import Ticks
from swarm.runtime.atomic import CheckpointFile, write_atomic

MAGIC = b"swarm-ros2-agent "


class CheckpointError(ValueError):
    """A checkpoint file that is not an agent's on a ROS 2 robot, or not of this version."""


@dataclass
class AgentState:
    """What the agent keeps beside its brain."""

    iterations: int  # ticks its brain has run, the checkpoint's tick included
    ticks: Ticks
    shared: dict[int, int] = field(default_factory=dict)  # peer -> tick of its last share

    def header(self) -> bytes:
        return MAGIC + json.dumps({"iterations": self.iterations, "ticks": self.ticks.state(),
                                   "shared": {str(j): t for j, t in self.shared.items()}},
                                  sort_keys=True).encode() + b"\n"


def write(path: Path, brain: RobotBrain, state: AgentState) -> None:
    """Replace `path` with this checkpoint (a killed process leaves this or the previous)."""
    with CheckpointFile(path).open() as f:
        f.write(state.header())
        brain.checkpoint_into(f)


def read(path: Path) -> tuple[RobotBrain, AgentState, bytes]:
    """The brain and agent state in `path`, and the file's bytes (CheckpointError: not one)."""
    blob = path.read_bytes()
    head, _, rest = blob.partition(b"\n")
    if not head.startswith(MAGIC):
        raise CheckpointError(f"{path}: not the checkpoint of an agent on a ROS 2 robot")
    try:
        h = json.loads(head[len(MAGIC):])
        state = AgentState(iterations=int(h["iterations"]), ticks=Ticks.from_state(h["ticks"]),
                           shared={int(j): int(t) for j, t in h["shared"].items()})
        brain = RobotBrain.restore(rest)
    except (ValueError, KeyError, TypeError, AttributeError, EOFError,
            pickle.UnpicklingError) as err:
        raise CheckpointError(f"{path}: {err}") from None
    return brain, state, blob


def archive(path: Path, blob: bytes, tick: int) -> Path:
    """Keep the checkpoint a process resumed from beside it, as a native agent does."""
    kept = path.with_name(f"{path.name}.resumed-{tick}")
    write_atomic(kept, blob, fsync=False)
    return kept
