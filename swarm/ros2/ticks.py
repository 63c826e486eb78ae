"""Tick numbers of an agent on a ROS 2 robot's time (`robot_agent.ros2_robot`).

Tick t is robot time `epoch + (t - shift) * dt`. The time is the robot's /clock where it
publishes one (epoch 0), else this machine's clock (epoch `WALL_EPOCH_NS`, 2025-01-01T00:00Z,
the same for every agent of every run, so that robots whose clocks agree also agree on tick
numbers). From that epoch a tick stays within the wire's bound (`MAX_TICK`, 2**40) for dt of
1 ms or more until 2059, and of 0.1 s for millennia. The shift is 0 unless the time the
ticks count changed under ticks already run: when a /clock first appears after ticks ran on
this machine's clock, or a resumed agent finds the other kind of time than its checkpoint's.
The ticks then shift so that the robot's time maps to no tick before the next one due: tick
numbers never go backwards, and `clock_tick` still gives the /clock's own tick, which ends a
run on a simulator's time. A time before its epoch (a machine clock never set) shifts the
ticks so that they start at 0, as the wire's ticks do.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

# 2025-01-01T00:00Z: this machine's clock counts ticks from here, in every agent and run
WALL_EPOCH_NS = 1_735_689_600 * 1_000_000_000
BASES = ("clock", "wall")
_NAMES = {"clock": "the robot's /clock", "wall": "this machine's clock"}


@dataclass
class Ticks:
    """The map between tick numbers and a robot's time, and its changes."""

    dt_ns: int
    base: str | None = None  # "clock" (its /clock) or "wall" (this machine's); None: not yet
    epoch_ns: int = 0
    shift: int = 0

    def __post_init__(self) -> None:
        if self.dt_ns <= 0:
            raise ValueError(f"dt_ns {self.dt_ns}: must be > 0")
        if self.base is not None and self.base not in BASES:
            raise ValueError(f"base {self.base!r}: must be one of {BASES}")

    def tick(self, robot_ns: int) -> int:
        """The tick that robot time `robot_ns` falls in."""
        return (robot_ns - self.epoch_ns) // self.dt_ns + self.shift

    def stamp(self, tick: int) -> int:
        """Where tick `tick` starts on the robot's time (the stamp of its cmd_vel)."""
        return self.epoch_ns + (tick - self.shift) * self.dt_ns

    def clock_tick(self, tick: int) -> int | None:
        """Tick `tick` counted on the robot's /clock from 0, or None off a /clock."""
        return tick - self.shift if self.base == "clock" else None

    def adopt(self, base: str, robot_ns: int, next_tick: int | None) -> str | None:
        """Count ticks on `base` from now on, robot time being `robot_ns`; shift them so
        that now is no tick before `next_tick` (None: no tick due yet). A sentence that
        says what changed when ticks had run on another time, else None."""
        if base not in BASES:
            raise ValueError(f"base {base!r}: must be one of {BASES}")
        if base == self.base:
            return None
        old = self.base
        self.base = base
        self.epoch_ns = 0 if base == "clock" else WALL_EPOCH_NS
        self.shift = 0
        raw = self.tick(robot_ns)
        first = 0 if next_tick is None else next_tick
        if raw < first:
            self.shift = first - raw
        if old is None or next_tick is None:
            return None
        return (f"its ticks now count {_NAMES[base]}, not {_NAMES[old]}: shifted by "
                f"{self.shift}, they go on from tick {next_tick}")

    def state(self) -> dict:
        return asdict(self)

    @classmethod
    def from_state(cls, state: dict) -> Ticks:
        base = state["base"]
        return cls(int(state["dt_ns"]), None if base is None else str(base),
                   int(state["epoch_ns"]), int(state["shift"]))
