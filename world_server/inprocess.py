"""A whole run in one process, for tests of the core and for profiling.

It wires `WorldSim` and one `RobotBrain` per robot exactly as the distributed runtime
does (same two-phase tick, same messages, encoded and decoded), but hands messages over
in memory. `swarm run` never uses it: it runs every robot in its own process over Zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from swarm.core.messages import Cmd, Sense, Share, Truth
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.core.world import World, load_world
from world_server.sim import WorldSim


@dataclass
class InProcessRun:
    """World + brains stepped together; keeps the truth of every tick."""

    settings: Settings
    world: World
    sim: WorldSim = field(init=False)
    brains: dict[int, RobotBrain] = field(init=False)
    truths: list[Truth] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sim = WorldSim(self.settings, self.world)
        self.brains = {k: RobotBrain(k, self.settings) for k in range(self.settings.robots)}

    @classmethod
    def create(cls, settings: Settings) -> InProcessRun:
        return cls(settings, load_world(settings.world))

    def tick(self) -> None:
        senses: dict[int, Sense] = {
            k: Sense.decode(m.encode()) for k, m in self.sim.sense_all().items()
        }
        inbox: dict[int, list[Share]] = {k: [] for k in senses}
        for k, sense in senses.items():
            for share in self.brains[k].on_sense(sense):
                if share.to in inbox:
                    inbox[share.to].append(Share.decode(share.encode(), sender=k))
        cmds: dict[int, Cmd] = {}
        for k in senses:
            cmds[k] = self.brains[k].on_shares(inbox[k])
        self.truths.append(self.sim.truth())
        self.sim.step(cmds)

    def run(self, ticks: int | None = None) -> InProcessRun:
        for _ in range(self.settings.iterations if ticks is None else ticks):
            self.tick()
        return self
